"""The real-skull case end to end: the head CT's bone (no mandible, from a real scanner,
never seen by the model) -> registration -> HF-GGR face -> compared with the CT's skin."""

import numpy as np
import pytest

pytestmark = [pytest.mark.realdata, pytest.mark.slow]


def test_real_ct_skull_reconstructs_end_to_end():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from reconstruct_ct import run

    res = run(subjects=24, resolution=3.0)
    reg = res["registration"]
    assert reg["ok"], reg["report"]
    assert 0.1 < reg["unmatched_share"] < 0.6  # the mandible (and thin bone) has no match
    ev = res["evaluation"]
    g = ev["similarity"]["global"]
    assert g is not None and 0.0 < g <= 1.0
    dev = ev["deviation_mm"]
    assert dev["covered_share"] > 0.3
    # a face of the right size in the right place: on average within a centimetre
    assert np.isfinite(dev["overall"]["mean_abs_mm"]) and dev["overall"]["mean_abs_mm"] < 10.0
    assert ev["similarity"]["local"]["chin"] is None  # the CT has no chin to compare
    # a real man's skull is far from the synthetic cohort's, and the user is told so
    assert res["skull_t2"] > res["skull_t2_held_out"]["p99"]
    assert len(res["warnings"]) == 1 and "extrapolation" in res["warnings"][0]

"""The head CT's soft-tissue thickness on the midline, re-measured with
scripts/measure_ct_thickness.py: it must match the table in docs/cohort.md ("Calibration
against the real head CT") and show the published adult order nasion > glabella > nasal
bones."""

import re
import sys
from pathlib import Path

import pytest

from tests.support import ct

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import measure_ct_thickness as m  # noqa: E402

pytestmark = pytest.mark.realdata

DOC = ROOT / "docs" / "cohort.md"
SECTION = "## Calibration against the real head CT"


def doc_along_normal(label: str) -> float:
    """The 'along normal' value (mm) of a row of the doc's CT table."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index(SECTION):].split("\n## ", 1)[0]
    hit = re.search(rf"^\| {re.escape(label)} \| ([0-9.]+)", section, flags=re.MULTILINE)
    assert hit, f"no row '{label}' in the CT table of {DOC.name}"
    return float(hit.group(1))


@pytest.fixture(scope="module")
def midline() -> dict[str, float]:
    """Thickness along the normal (mm) at the midline landmarks, with the CT's bone at
    marching-cubes step 1 (cached by tests/support/ct.py)."""
    try:
        ct.ct_path()
        vol, bone = m.Volume.load(), m.Bone.load()
    except ct.CTDataMissing as exc:
        pytest.fail(str(exc), pytrace=False)
    pts = m.midline_landmarks(vol)
    return {k: m.thickness_at(vol, bone, pts[k])[0]
            for k in ("glabella", "nasion", "mid-nasal", "rhinion")}


@pytest.mark.parametrize("label", ["glabella", "nasion", "mid-nasal"])
def test_midline_thickness_matches_the_doc(midline, label):
    assert abs(midline[label] - doc_along_normal(label)) <= 1.0, (label, midline[label])


def test_midline_thickness_in_the_published_adult_order(midline):
    assert midline["nasion"] > midline["glabella"] > midline["mid-nasal"]
    assert midline["glabella"] > midline["rhinion"]
    assert 1.0 < midline["rhinion"] < 4.0 and 3.0 < midline["glabella"] < 7.0

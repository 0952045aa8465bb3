import numpy as np
import pytest

from cfr_addon.engine.mesh import TriMesh
from cfr_addon.engine.regions import REGIONS
from cfr_addon.engine.shapes import icosphere
from cfr_addon.engine.similarity import (
    Similarity,
    abs_pearson,
    compare_features,
    deviation_map,
    deviation_stats,
    ratings_agreement,
    read_ratings,
    region_global_correlation,
    region_means,
    signed_distance,
)


def test_abs_pearson_matches_numpy_and_refuses_undefined_cases():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=50), rng.normal(size=50)
    assert np.isclose(abs_pearson(a, b), abs(np.corrcoef(a, b)[0, 1]))
    assert np.isclose(abs_pearson(a, -3 * a + 1), 1.0)
    assert abs_pearson(a, np.full(50, 0.3)) is None
    assert abs_pearson(a[:2], b[:2]) is None
    with pytest.raises(ValueError, match="length"):
        abs_pearson(a, b[:-1])


def test_compare_features_global_local_and_small_regions():
    rng = np.random.default_rng(1)
    f = rng.uniform(0, 1, (36, 20))
    labels = np.repeat(np.arange(6), 120).reshape(36, 20)
    labels[0, :3] = 0
    labels[labels == 5] = 4  # no chin vertices at all
    labels[0, 0] = 5  # one chin vertex
    same = compare_features(f, f, labels)
    assert same.global_ == pytest.approx(1.0)
    assert all(same.local[r] == pytest.approx(1.0) for r in REGIONS[:5])
    assert same.local["chin"] is None and "1 network vertices" in same.reasons["chin"]
    noisy = compare_features(f, f + rng.normal(0, 0.3, f.shape), labels)
    assert 0.3 < noisy.global_ < 0.9
    with pytest.raises(ValueError):
        compare_features(f, f, labels[:10])


def test_deviation_of_concentric_spheres():
    inner = icosphere(5, radius=50.0)
    outer = icosphere(4, radius=52.0)  # a different triangulation, 2 mm outside
    dev = deviation_map(outer, inner)
    slack = 50.0 * (1 - np.cos(inner.mean_edge_length / 50.0))
    assert np.all(np.abs(dev.signed_mm - 2.0) <= slack + 1e-6)
    st = dev.overall
    assert st.mean_mm == pytest.approx(2.0, abs=slack)
    assert st.share_within["1.0"] == 0.0 and st.share_within["2.5"] == 1.0
    assert st.area_mm2 == pytest.approx(outer.total_area)
    back = deviation_map(inner, outer)
    assert back.overall.mean_mm < -1.9  # inside the original: negative
    lab = np.where(outer.vertices[:, 2] > 0, 0, 2)
    per = deviation_map(outer, inner, lab).by_region
    assert per["forehead"] is not None and per["nose"] is not None and per["eyes"] is None


def test_deviation_stats_are_area_weighted():
    d = np.array([0.5, -2.0, 4.0, 10.0])
    w = np.array([3.0, 1.0, 1.0, 0.0])
    st = deviation_stats(d, w)
    assert st.mean_mm == pytest.approx((1.5 - 2 + 4) / 5)
    assert st.rms_mm == pytest.approx(np.sqrt((0.75 + 4 + 16) / 5))
    assert st.share_within == {"1.0": 0.6, "2.5": 0.8, "5.0": 1.0}
    assert st.p95_abs_mm == 4.0


def test_signed_distance_sign_follows_outward_normals():
    m = icosphere(3, radius=10.0)
    pts = np.array([[0, 0, 12.0], [0, 0, 8.0]])
    d, _ = signed_distance(pts, m)
    assert d[0] > 1.9 and d[1] < -1.9
    flipped = TriMesh(m.vertices, m.faces[:, ::-1])
    assert np.allclose(signed_distance(pts, flipped)[0], -d)


def _case(g, loc):
    return Similarity(g, dict(zip(REGIONS, loc, strict=True)), dict.fromkeys(REGIONS, 10))


def test_cohort_tables():
    rng = np.random.default_rng(2)
    g = rng.uniform(0.4, 0.9, 20)
    nose = g + rng.normal(0, 0.02, 20)
    eyes = rng.uniform(0.2, 0.8, 20)
    cases = [_case(g[i], [0.5, eyes[i], nose[i], 0.6, 0.7, None]) for i in range(20)]
    means = region_means(cases)
    assert means["global"] == pytest.approx(g.mean()) and means["chin"] is None
    corr = region_global_correlation(cases)
    assert corr["nose"] == pytest.approx(abs(np.corrcoef(nose, g)[0, 1]))
    assert corr["nose"] > 0.9 and corr["eyes"] < corr["nose"]
    assert corr["forehead"] is None and corr["chin"] is None  # constant / missing


def test_ratings_agreement(tmp_path):
    csv_text = """case,rater,degree,most_similar,least_similar
a,r1,highly,nose,eyes
a,r2,sufficiently,nose,mouth
a,r3,70-90,cheeks,eyes
b,r1,lowly,,
b,r2,slightly,,
"""
    p = tmp_path / "ratings.csv"
    p.write_text(csv_text)
    ratings = read_ratings(p)
    assert len(ratings) == 5 and ratings[2].degree == "highly"
    res = {"a": _case(0.85, [0.5, 0.3, 0.9, 0.6, 0.7, 0.8]),
           "b": _case(0.6, [0.5, 0.3, 0.9, 0.6, 0.7, 0.8])}
    out = ratings_agreement(ratings, res)
    lo, hi = out["cases"]["a"]["interval"]
    assert lo == pytest.approx((70 + 90 + 70) / 300) and hi == pytest.approx((90 + 100 + 90) / 300)
    assert out["cases"]["a"]["agrees"] and not out["cases"]["b"]["agrees"]
    assert out["share_agreeing"] == 0.5
    assert out["most_similar_match"] == 1.0 and out["least_similar_match"] == 1.0
    assert out["n_scored"] == 2 and out["region_ties"] == []
    p.write_text("case,rater,degree\na,r1,great\n")
    with pytest.raises(ValueError, match="line 2"):
        read_ratings(p)

def test_ratings_agreement_leaves_out_missing_cases_and_ties(tmp_path):
    p = tmp_path / "ratings.csv"
    p.write_text("case,rater,degree,most_similar,least_similar\n"
                 "a,r1,highly,nose,eyes\n"
                 "a,r2,highly,eyes,mouth\n"  # raters split 1:1 on both regions
                 "b,r1,highly,nose,eyes\n"
                 "c,r1,lowly,,\n")  # c has no objective result
    res = {"a": _case(0.8, [0.5, 0.3, 0.9, 0.6, 0.7, 0.8]),
           "b": _case(0.8, [0.5, 0.3, 0.9, 0.9, 0.7, 0.8])}  # nose ties with mouth
    out = ratings_agreement(ratings := read_ratings(p), res)
    assert len(ratings) == 4
    assert out["n_cases"] == 3 and out["n_scored"] == 2 and out["missing_cases"] == ["c"]
    assert out["share_agreeing"] == 1.0  # a and b agree; c is not counted as disagreeing
    assert out["cases"]["c"]["agrees"] is None
    # a: raters tie on both; b: the objective most similar region ties, least is clear
    assert set(out["region_ties"]) == {"a:most_similar", "a:least_similar", "b:most_similar"}
    assert out["most_similar_match"] is None and out["least_similar_match"] == 1.0



def test_deviation_leaves_out_what_the_original_does_not_cover():
    from cfr_addon.engine.shapes import grid_patch

    orig = grid_patch(21, 21, (10.0, 10.0))
    recon = grid_patch(25, 21, (12.0, 10.0), jitter=0.2)
    recon = recon.with_vertices(recon.vertices + [0, 0, 1.0])
    dev = deviation_map(recon, orig)
    x = recon.vertices[:, 0]
    assert np.allclose(dev.signed_mm[x < 9.9], 1.0)
    assert np.isnan(dev.signed_mm[x > 10.1]).all()
    assert dev.overall.mean_mm == pytest.approx(1.0, abs=1e-3)  # a few just past the rim
    assert dev.covered_share == pytest.approx(10.0 / 12.0, abs=0.03)

import numpy as np
import pytest

from cfr_addon.engine import colormaps as C
from cfr_addon.engine.regions import REGION_COLORS, UNLABELLED


def test_srgb_transfer_round_trips_and_matches_known_values():
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(C.linear_to_srgb(C.srgb_to_linear(x)), x, atol=1e-12)
    assert C.srgb_to_linear(0.5) == pytest.approx(0.214041, abs=1e-6)  # IEC 61966-2-1
    assert C.srgb_to_linear(0.04045) == pytest.approx(0.04045 / 12.92)


def test_oklab_of_white_and_black_and_round_trip():
    lab = C.srgb_to_oklab(np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(lab, [[1, 0, 0], [0, 0, 0]], atol=1e-4)  # Ottosson's values
    rgb = np.random.default_rng(0).random((50, 3))
    np.testing.assert_allclose(C.oklab_to_srgb(C.srgb_to_oklab(rgb)), rgb, atol=1e-6)


def test_shape_index_map_is_viridis():
    mpl = pytest.importorskip("matplotlib")
    t = np.linspace(0, 1, 256)
    ref = mpl.colormaps["viridis"](t)[:, :3]
    assert np.abs(C.SHAPE_INDEX.srgb(t) - ref).max() < 0.01


def _lightness(cmap, t):
    return C.srgb_to_oklab(cmap.srgb(t))[:, 0]


def test_deviation_map_is_symmetric_red_out_blue_in():
    t = np.linspace(0, 1, 201)
    L = _lightness(C.DEVIATION, t)
    np.testing.assert_allclose(L, L[::-1], atol=1e-3)  # same lightness at +d and -d
    assert np.all(np.diff(L[:101]) > 0) and np.all(np.diff(L[100:]) < 0)  # white middle
    rgb = C.DEVIATION.srgb(np.array([0.0, 0.25, 0.5, 0.75, 1.0]))
    assert (rgb[:2, 2] > rgb[:2, 0]).all() and (rgb[3:, 0] > rgb[3:, 2]).all()
    assert rgb[2].min() > 0.9
    # values beyond the range take the end colours, NaN the no-value grey
    out = C.DEVIATION.rgba(np.array([-50.0, 50.0, np.nan]), -5, 5, linear=False)
    np.testing.assert_allclose(out[:2, :3], rgb[[0, 4]], atol=1e-12)
    np.testing.assert_allclose(out[2, :3], C.NO_VALUE)
    assert out.dtype == np.float32 and (out[:, 3] == 1).all()


def test_sequential_maps_get_lighter_monotonically():
    t = np.linspace(0, 1, 201)
    for cmap in (C.SHAPE_INDEX, C.SIMILARITY):
        assert np.all(np.diff(_lightness(cmap, t)) > 0), cmap.name


def test_rgba_linear_is_srgb_decoded():
    v = np.array([0.0, 0.3, 1.0])
    np.testing.assert_allclose(C.SHAPE_INDEX.rgba(v, 0, 1)[:, :3],
                               C.srgb_to_linear(C.SHAPE_INDEX.rgba(v, 0, 1, linear=False)[:, :3]),
                               atol=1e-6)
    with pytest.raises(ValueError, match="vmax > vmin"):
        C.SHAPE_INDEX.rgba(v, 1, 1)


def test_region_colours_and_unlabelled():
    lab = np.array([0, 1, 2, 3, 4, 5, UNLABELLED, 9])
    out = C.region_rgba(lab, linear=False)
    np.testing.assert_allclose(out[:6, :3], REGION_COLORS, atol=1e-6)
    np.testing.assert_allclose(out[6:, :3], [C.NO_VALUE] * 2, atol=1e-6)
    np.testing.assert_allclose(C.region_rgba(lab)[:6, :3], C.srgb_to_linear(REGION_COLORS),
                               atol=1e-6)


def test_legend_stops():
    stops = C.DEVIATION.stops(-5.0, 5.0, 5)
    assert [v for v, _ in stops] == [-5.0, -2.5, 0.0, 2.5, 5.0]
    np.testing.assert_allclose(stops[2][1], C.DEVIATION.srgb(np.array([0.5]))[0])

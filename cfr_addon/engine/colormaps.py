"""Colour maps for the layers the add-on paints on meshes (pure numpy, no bpy).

- `SHAPE_INDEX`: viridis (perceptually uniform, colour-blind safe), cap 0 dark purple ...
  cup 1 yellow; the anchors are matplotlib's viridis (CC0, van der Walt and Smith) sampled
  at 33 points, interpolated linearly in sRGB.
- `DEVIATION`: diverging blue - near-white - red, made here by interpolating in Oklab
  (Ottosson 2020) so that lightness falls symmetrically from the middle: red = the
  reconstruction lies OUTSIDE the original (positive signed distance), blue = inside.
- `SIMILARITY`: sequential dark red (poor) - orange - pale yellow (good), also in Oklab.
- `UNCERTAINTY`: sequential pale (confident) - lilac - deep purple (uncertain), in Oklab, for
  a reconstruction's predictive SD (mm); unlike the other maps so it is not read as a score.
- `region_rgba`: the evaluation paper's region colours (regions.REGION_COLORS).

Maps take values and a stated range and return (N, 4) RGBA. Blender colour attributes
store *linear* RGB, so `rgba(..., linear=True)` converts from sRGB; legends (UI swatches)
use sRGB. NaN values get the map's `nan_color` ("no value").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .regions import REGION_COLORS, UNLABELLED


# ------------------------------------------------------------------ colour spaces
def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB (any shape, 0-1) to linear RGB (the IEC 61966-2-1 transfer function)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear RGB (any shape, 0-1) to sRGB."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


# Oklab (Ottosson 2020): linear sRGB -> LMS -> cube root -> Lab
_M1 = np.array([[0.4122214708, 0.5363325363, 0.0514459929],
                [0.2119034982, 0.6806995451, 0.1073969566],
                [0.0883024619, 0.2817188376, 0.6299787005]])
_M2 = np.array([[0.2104542553, 0.7936177850, -0.0040720468],
                [1.9779984951, -2.4285922050, 0.4505937099],
                [0.0259040371, 0.7827717662, -0.8086757660]])


def srgb_to_oklab(c: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB -> (N, 3) Oklab (L in 0-1)."""
    lms = srgb_to_linear(c) @ _M1.T
    return np.cbrt(lms) @ _M2.T


def oklab_to_srgb(lab: np.ndarray) -> np.ndarray:
    """(N, 3) Oklab -> (N, 3) sRGB, clipped to the gamut."""
    lms = (np.asarray(lab, dtype=np.float64) @ np.linalg.inv(_M2).T) ** 3
    return linear_to_srgb(lms @ np.linalg.inv(_M1).T)


def oklch(lch: list[tuple[float, float, float]]) -> np.ndarray:
    """(K, 3) sRGB of Oklch triples (lightness 0-1, chroma, hue in degrees): anchors with
    equal lightness on both sides make a diverging map symmetric."""
    a = np.asarray(lch, dtype=np.float64)
    h = np.radians(a[:, 2])
    return oklab_to_srgb(np.stack([a[:, 0], a[:, 1] * np.cos(h), a[:, 1] * np.sin(h)], axis=1))


def oklab_ramp(anchors_srgb: np.ndarray, n: int = 65) -> np.ndarray:
    """(n, 3) sRGB table through the anchors (K, 3), evenly spaced, interpolated in Oklab."""
    lab = srgb_to_oklab(np.asarray(anchors_srgb, dtype=np.float64))
    x = np.linspace(0.0, 1.0, len(lab))
    t = np.linspace(0.0, 1.0, n)
    out = np.stack([np.interp(t, x, lab[:, k]) for k in range(3)], axis=1)
    return oklab_to_srgb(out)


# ------------------------------------------------------------------ maps
@dataclass(frozen=True)
class Colormap:
    """table (K, 3) sRGB at evenly spaced positions 0..1; nan_color (3,) sRGB."""

    name: str
    table: np.ndarray
    nan_color: tuple[float, float, float]

    def srgb(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) sRGB at positions t (N,) in [0, 1] (clipped); NaN -> nan_color."""
        t = np.asarray(t, dtype=np.float64).ravel()
        ok = np.isfinite(t)
        x = np.linspace(0.0, 1.0, len(self.table))
        tc = np.clip(np.where(ok, t, 0.0), 0.0, 1.0)
        out = np.stack([np.interp(tc, x, self.table[:, k]) for k in range(3)], axis=1)
        out[~ok] = self.nan_color
        return out

    def rgba(self, values: np.ndarray, vmin: float, vmax: float, *,
             linear: bool = True) -> np.ndarray:
        """(N, 4) float32 RGBA for values (N,) over the range [vmin, vmax] (clipped at the
        ends); linear RGB for Blender colour attributes unless linear=False."""
        if not vmax > vmin:
            raise ValueError("the colour range needs vmax > vmin")
        t = (np.asarray(values, dtype=np.float64).ravel() - vmin) / (vmax - vmin)
        rgb = self.srgb(t)
        if linear:
            rgb = srgb_to_linear(rgb)
        return np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1).astype(np.float32)

    def stops(self, vmin: float, vmax: float, n: int = 5) -> list[tuple[float, tuple]]:
        """n legend entries (value, sRGB (3,)) from vmin to vmax."""
        v = np.linspace(vmin, vmax, n)
        rgb = self.srgb((v - vmin) / (vmax - vmin))
        return [(float(a), tuple(float(c) for c in b)) for a, b in zip(v, rgb, strict=False)]


_VIRIDIS_33 = np.array([
    [0.2670, 0.0049, 0.3294], [0.2770, 0.0503, 0.3757], [0.2823, 0.0950, 0.4173],
    [0.2829, 0.1359, 0.4534], [0.2788, 0.1755, 0.4834], [0.2706, 0.2141, 0.5071],
    [0.2590, 0.2515, 0.5247], [0.2450, 0.2877, 0.5373], [0.2297, 0.3224, 0.5457],
    [0.2143, 0.3556, 0.5512], [0.1994, 0.3876, 0.5546], [0.1856, 0.4186, 0.5568],
    [0.1727, 0.4488, 0.5579], [0.1607, 0.4785, 0.5581], [0.1490, 0.5081, 0.5572],
    [0.1378, 0.5375, 0.5549], [0.1276, 0.5669, 0.5506], [0.1206, 0.5964, 0.5436],
    [0.1206, 0.6258, 0.5335], [0.1323, 0.6550, 0.5197], [0.1579, 0.6838, 0.5017],
    [0.1966, 0.7118, 0.4792], [0.2461, 0.7389, 0.4520], [0.3041, 0.7647, 0.4199],
    [0.3692, 0.7889, 0.3829], [0.4401, 0.8111, 0.3410], [0.5160, 0.8312, 0.2943],
    [0.5958, 0.8487, 0.2433], [0.6785, 0.8637, 0.1895], [0.7624, 0.8764, 0.1371],
    [0.8456, 0.8873, 0.0997], [0.9261, 0.8973, 0.1041], [0.9932, 0.9062, 0.1439],
])

#: Grey for "no value" (not computed, not covered, undefined score).
NO_VALUE = (0.45, 0.45, 0.45)

SHAPE_INDEX = Colormap("viridis", _VIRIDIS_33, (0.75, 0.75, 0.75))
DEVIATION = Colormap("blue-white-red", oklab_ramp(oklch([
    (0.40, 0.16, 262.0),  # far inside: dark blue
    (0.62, 0.15, 258.0),  # inside: blue
    (0.95, 0.00, 0.0),    # on the original: near-white
    (0.62, 0.17, 30.0),   # outside: red
    (0.40, 0.14, 25.0),   # far outside: dark red
])), NO_VALUE)
SIMILARITY = Colormap("red-yellow", oklab_ramp(np.array([
    [0.40, 0.00, 0.10],   # poor: dark red
    [0.85, 0.30, 0.10],   # orange-red
    [1.00, 0.75, 0.20],   # amber
    [1.00, 0.98, 0.75],   # good: pale yellow
])), NO_VALUE)
UNCERTAINTY = Colormap("white-purple", oklab_ramp(np.array([
    [0.97, 0.96, 0.93],   # 0 mm: pale, confident
    [0.80, 0.72, 0.88],
    [0.55, 0.38, 0.72],
    [0.30, 0.10, 0.45],   # the range or more: deep purple, uncertain
])), NO_VALUE)


def region_rgba(labels: np.ndarray, *, linear: bool = True) -> np.ndarray:
    """(N, 4) float32 RGBA of region labels (N,) (regions.REGION_COLORS; UNLABELLED and
    anything out of range -> NO_VALUE grey)."""
    lab = np.asarray(labels).ravel()
    ok = (lab >= 0) & (lab < len(REGION_COLORS)) & (lab != UNLABELLED)
    rgb = np.tile(np.asarray(NO_VALUE, dtype=np.float64), (lab.size, 1))
    rgb[ok] = REGION_COLORS[lab[ok]]
    if linear:
        rgb = srgb_to_linear(rgb)
    return np.concatenate([rgb, np.ones((lab.size, 1))], axis=1).astype(np.float32)

"""How close a reconstructed face is to the original.

- Global and local similarity of the evaluation paper (Zhao et al. 2014, eq. 5 and section
  2.5): |Pearson r| between the features of corresponding network vertices, over all of
  them and within each of the six regions.
- Deviation maps, which forensic studies report beside it: signed point-to-surface distance
  from the reconstruction to the original (mm; positive where the reconstruction lies
  outside the original, along the original's outward normal), with mean, RMS, 95th
  percentile and the share of area within +-1, +-2.5 and +-5 mm, overall and per region.
- Cohort statistics of the paper's section 3: mean similarity per region (its Table 4), the
  |r| between each region's similarity and the global one across cases (Table 3), and
  agreement with human ratings (its section 3.1).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mesh import SurfacePoints, TriMesh
from .proximity import ClosestPoint
from .regions import REGIONS

#: Fewer corresponding vertices than this in a region: its similarity is not a number.
MIN_VERTICES = 5
DEVIATION_BANDS_MM = (1.0, 2.5, 5.0)


def abs_pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    """|Pearson r| of two equally long feature vectors; None when it is undefined (fewer
    than 3 values, or one of them constant)."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"feature vectors differ in length: {a.size} and {b.size}")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size < 3:
        return None
    da, db = a - a.mean(), b - b.mean()
    den = np.sqrt((da @ da) * (db @ db))
    scale = max(np.abs(a).max(), np.abs(b).max(), 1e-300)
    if den <= 1e-12 * scale * scale * a.size:
        return None
    return float(min(abs(da @ db) / den, 1.0))


@dataclass(frozen=True)
class Similarity:
    """Global similarity, local similarity per region name (None: too few vertices or no
    variation, see `reasons`), and the number of network vertices per region."""

    global_: float | None
    local: dict[str, float | None]
    counts: dict[str, int]
    reasons: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"global": self.global_, "local": self.local, "counts": self.counts,
                "reasons": self.reasons}


def compare_features(original: np.ndarray, reconstructed: np.ndarray, labels: np.ndarray,
                     min_vertices: int = MIN_VERTICES) -> Similarity:
    """Similarity of two faces from the features of their corresponding network vertices
    (any shape, e.g. (m, n)) and one region label per network vertex (same shape)."""
    o = np.asarray(original, dtype=np.float64).ravel()
    r = np.asarray(reconstructed, dtype=np.float64).ravel()
    lab = np.asarray(labels).ravel()
    if not (o.size == r.size == lab.size):
        raise ValueError("features and labels must describe the same network vertices")
    local, counts, reasons = {}, {}, {}
    for k, name in enumerate(REGIONS):  # six regions
        sel = lab == k
        counts[name] = int(sel.sum())
        if counts[name] < min_vertices:
            local[name] = None
            reasons[name] = f"{counts[name]} network vertices (< {min_vertices})"
            continue
        local[name] = abs_pearson(o[sel], r[sel])
        if local[name] is None:
            reasons[name] = "no variation of the feature in this region"
    g = abs_pearson(o, r)
    if g is None:
        reasons["global"] = "no variation of the feature"
    return Similarity(g, local, counts, reasons)


# ================================================================= deviation maps
@dataclass(frozen=True)
class DeviationStats:
    mean_mm: float
    mean_abs_mm: float
    rms_mm: float
    p95_abs_mm: float
    share_within: dict[str, float]  # "1.0" -> share of area with |d| <= 1 mm
    area_mm2: float

    def to_dict(self) -> dict:
        return self.__dict__.copy()


@dataclass(frozen=True)
class Deviation:
    """Per reconstructed vertex: signed distance (V,) mm (NaN where the original does not
    cover it: the closest original point lies on the original's rim); statistics over the
    covered vertices, overall and per region (None for regions without vertices)."""

    signed_mm: np.ndarray
    overall: DeviationStats
    by_region: dict[str, DeviationStats | None]
    covered_share: float = 1.0


def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][np.searchsorted(c, q * c[-1])])


def deviation_stats(d: np.ndarray, area: np.ndarray) -> DeviationStats:
    """Area-weighted statistics of signed distances d (N,) mm with vertex areas (N,)."""
    w = np.asarray(area, dtype=np.float64)
    tot = float(w.sum())
    ad = np.abs(d)
    share = {f"{b}": float(w[ad <= b].sum() / tot) for b in DEVIATION_BANDS_MM}
    return DeviationStats(
        mean_mm=float(np.average(d, weights=w)),
        mean_abs_mm=float(np.average(ad, weights=w)),
        rms_mm=float(np.sqrt(np.average(d * d, weights=w))),
        p95_abs_mm=_weighted_quantile(ad, w, 0.95),
        share_within=share,
        area_mm2=tot,
    )


def signed_distance(points: np.ndarray, surface: TriMesh,
                    query: ClosestPoint | None = None) -> tuple[np.ndarray, SurfacePoints]:
    """Signed distance (N,) mm from points (N, 3) to the surface (positive on the side its
    outward normals point to) and the closest surface points (N,)."""
    query = ClosestPoint(surface) if query is None else query
    pts, dist = query.query(points)
    cp = pts.xyz(surface)
    normal = pts.interpolate(surface, surface.vertex_normals)
    side = np.einsum("nc,nc->n", np.asarray(points) - cp, normal)
    # on the surface itself the side is meaningless; elsewhere it decides the sign
    return np.where(side < 0, -dist, dist), pts


def deviation_map(reconstruction: TriMesh, original: TriMesh,
                  labels: np.ndarray | None = None) -> Deviation:
    """Deviation of every reconstructed vertex from the original surface, with statistics
    overall and per region (labels (V_recon,) region indices, -1 = none)."""
    d, pts = signed_distance(reconstruction.vertices, original)
    d = np.where(beyond_rim(original, pts, reconstruction.vertices), np.nan, d)
    return deviation_from(d, reconstruction.vertex_areas, labels)


def beyond_rim(mesh: TriMesh, pts: SurfacePoints, points: np.ndarray) -> np.ndarray:
    """(K,) True for query points (K, 3) that lie beyond the mesh's boundary: their closest
    surface points `pts` are on the rim and the offset to them is not along the surface
    normal (points above the surface near the rim are not beyond it)."""
    off = np.asarray(points) - pts.xyz(mesh)
    dist = np.linalg.norm(off, axis=1)
    normal = pts.interpolate(mesh, mesh.vertex_normals)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    along = np.abs(np.einsum("kc,kc->k", off, normal))
    sideways = along < 0.95 * dist
    return on_rim(mesh, pts) & sideways & (dist > 1e-9 * max(mesh.bbox_diagonal, 1e-300))


def on_rim(mesh: TriMesh, pts: SurfacePoints) -> np.ndarray:
    """(K,) True for surface points on the mesh's boundary (a boundary vertex, or on a
    boundary edge): where a closest-point query lands when the query lies beyond the rim."""
    f = mesh.faces[pts.face]
    bv = mesh.boundary_vertex_mask[f]
    tol = 1e-9
    at_vertex = (bv & (pts.bary > 1 - tol)).any(axis=1)
    # on edge i (opposite corner i) when bary_i ~ 0 and that edge is a boundary edge
    be = mesh.edge_face_count[mesh.face_edges[pts.face]] == 1
    on_edge = (be & (pts.bary < tol)).any(axis=1)
    return at_vertex | on_edge


def deviation_from(d: np.ndarray, area: np.ndarray, labels: np.ndarray | None = None
                   ) -> Deviation:
    """Statistics of signed distances d (V,) mm (NaN = not covered, left out) at vertices
    with areas (V,) mm^2, overall and per region (labels (V,), -1 = none)."""
    ok = np.isfinite(d)
    if not ok.any():
        raise ValueError("The two surfaces do not overlap: align them first.")
    overall = deviation_stats(d[ok], area[ok])
    by_region: dict[str, DeviationStats | None] = {}
    for k, name in enumerate(REGIONS):
        sel = ok & (np.zeros(len(d), bool) if labels is None else (np.asarray(labels) == k))
        by_region[name] = deviation_stats(d[sel], area[sel]) if sel.any() else None
    covered = float(area[ok].sum() / max(area.sum(), 1e-300))
    return Deviation(d, overall, by_region, covered)


def shape_index_difference(si_reconstruction: np.ndarray, reconstruction: TriMesh,
                           si_original: np.ndarray, original: TriMesh) -> np.ndarray:
    """(V_recon,) shape index of the reconstruction minus that of the original at the
    closest original point (interpolated)."""
    pts, _ = ClosestPoint(original).query(reconstruction.vertices)
    return np.asarray(si_reconstruction) - pts.interpolate(original, si_original)


# ============================================================= cohort statistics
def region_means(cases: list[Similarity]) -> dict[str, float | None]:
    """Mean similarity per region and global over cases (paper Table 4), skipping cases
    where a region has no number."""
    out = {}
    for name in ("global", *REGIONS):
        vals = [c.global_ if name == "global" else c.local[name] for c in cases]
        vals = [v for v in vals if v is not None]
        out[name] = float(np.mean(vals)) if vals else None
    return out


def region_global_correlation(cases: list[Similarity]) -> dict[str, float | None]:
    """|r| across cases between each region's similarity and the global one (Table 3)."""
    out = {}
    for name in REGIONS:
        pairs = [(c.local[name], c.global_) for c in cases
                 if c.local[name] is not None and c.global_ is not None]
        if len(pairs) < 3:
            out[name] = None
            continue
        a, b = np.array(pairs).T
        out[name] = abs_pearson(a, b)
    return out


#: The paper's five rating degrees and their similarity intervals (percent).
DEGREES = {
    "sufficiently": (90.0, 100.0),
    "highly": (70.0, 90.0),
    "somewhat": (50.0, 70.0),
    "slightly": (30.0, 50.0),
    "lowly": (0.0, 30.0),
}


@dataclass(frozen=True)
class Rating:
    case: str
    rater: str
    degree: str
    most_similar: str | None = None
    least_similar: str | None = None


def read_ratings(path: str | Path) -> list[Rating]:
    """Human ratings from a CSV with columns case, rater, degree (one of DEGREES, or its
    interval such as '70-90'), and optional most_similar, least_similar (region names)."""
    by_interval = {f"{int(lo)}-{int(hi)}": k for k, (lo, hi) in DEGREES.items()}
    out = []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"case", "rater", "degree"} <= set(rows[0]):
        raise ValueError(f"{path}: the ratings CSV needs the columns case, rater, degree")
    for n, row in enumerate(rows, start=2):  # one iteration per rating
        deg = row["degree"].strip().lower().split()[0] if row["degree"].strip() else ""
        deg = by_interval.get(deg.rstrip("%"), deg)
        if deg not in DEGREES:
            raise ValueError(f"{path} line {n}: degree {row['degree']!r} is not one of "
                             f"{', '.join(DEGREES)}")
        regions = []
        for key in ("most_similar", "least_similar"):
            val = (row.get(key) or "").strip().lower() or None
            if val is not None and val not in REGIONS:
                raise ValueError(f"{path} line {n}: {key} {val!r} is not one of "
                                 f"{', '.join(REGIONS)}")
            regions.append(val)
        out.append(Rating(row["case"].strip(), row["rater"].strip(), deg, *regions))
    return out


def _single_choice(names: list[str]) -> str | None:
    """The one name chosen most often, or None when several share the most votes."""
    uniq, counts = np.unique(names, return_counts=True)
    best = np.flatnonzero(counts == counts.max())
    return str(uniq[best[0]]) if best.size == 1 else None


def ratings_agreement(ratings: list[Rating], results: dict[str, Similarity]) -> dict:
    """The paper's comparison with human judgement.

    Per case: the interval [mean of the raters' lower limits, mean of their upper limits]
    (as fractions), whether the objective global similarity falls inside it; the share of
    cases that agree, over the cases that have an objective similarity (cases without one
    are listed in "missing_cases", not counted as disagreeing). For regions: how often the
    objective most / least similar region (highest / lowest local similarity) is the one
    most raters named; cases where raters' votes or the objective values tie are listed in
    "region_ties" and left out of those shares rather than broken arbitrarily.
    """
    cases = sorted({r.case for r in ratings})
    per_case: dict[str, dict] = {}
    agree, scored = 0, 0
    hits = {"most": 0, "least": 0}
    counted = {"most": 0, "least": 0}
    ties: list[str] = []
    for case in cases:  # one iteration per case
        rs = [r for r in ratings if r.case == case]
        lo = float(np.mean([DEGREES[r.degree][0] for r in rs])) / 100.0
        hi = float(np.mean([DEGREES[r.degree][1] for r in rs])) / 100.0
        res = results.get(case)
        g = None if res is None else res.global_
        inside = g is not None and lo <= g <= hi
        if g is not None:
            scored += 1
            agree += bool(inside)
        entry = {"interval": [lo, hi], "objective": g, "agrees": inside if g is not None
                 else None, "raters": len(rs)}
        local = {} if res is None else {k: v for k, v in res.local.items() if v is not None}
        for key, counter, pick in (("most_similar", "most", max), ("least_similar", "least",
                                                                   min)):
            votes = [getattr(r, key) for r in rs if getattr(r, key)]
            if not votes or not local:
                continue
            best = pick(local.values())
            tied_objective = sum(v == best for v in local.values()) > 1
            choice = _single_choice(votes)
            if choice is None or tied_objective:
                ties.append(f"{case}:{key}")
                continue
            obj = next(k for k, v in local.items() if v == best)
            entry[f"{counter}_raters"] = choice
            entry[f"{counter}_objective"] = obj
            counted[counter] += 1
            hits[counter] += choice == obj
        per_case[case] = entry
    return {
        "cases": per_case,
        "n_cases": len(cases),
        "n_scored": scored,
        "share_agreeing": agree / scored if scored else None,
        "most_similar_match": hits["most"] / counted["most"] if counted["most"] else None,
        "least_similar_match": hits["least"] / counted["least"] if counted["least"] else None,
        "missing_cases": [c for c in cases if results.get(c) is None
                          or results[c].global_ is None],
        "region_ties": ties,
    }

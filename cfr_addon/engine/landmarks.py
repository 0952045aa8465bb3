"""Orientation frame, nose tip and mid-brow point of a face, and cropping a head to its face.

The frame is Blender's front view unless told otherwise: the face looks toward -Y
(`forward`), +Z is up; `right` is the subject's own right side (-X in that view). Every
heuristic here is scaled by the mesh's own size (mean edge length, lateral extent), never
by absolute millimetres, and every automatic choice has a manual override.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geodesic import HeatGeodesics
from .mesh import (
    MeshError,
    Repaired,
    SurfacePoints,
    TriMesh,
    clean_for_geodesics,
    compose,
    keep_component,
    submesh,
)
from .proximity import closest_points
from .tracing import iso_lines


@dataclass(frozen=True)
class Frame:
    """Unit vectors: `forward` (where the face looks) and `up`, made orthonormal."""

    forward: np.ndarray
    up: np.ndarray

    def __post_init__(self) -> None:
        f = np.asarray(self.forward, dtype=np.float64)
        u = np.asarray(self.up, dtype=np.float64)
        nf = np.linalg.norm(f)
        if not np.isfinite(f).all() or nf == 0:
            raise ValueError("frame forward vector must be finite and non-zero")
        f = f / nf
        u = u - (u @ f) * f
        nu = np.linalg.norm(u)
        if not np.isfinite(u).all() or nu < 1e-6:
            raise ValueError("frame up vector must not be parallel to forward")
        object.__setattr__(self, "forward", f)
        object.__setattr__(self, "up", u / nu)

    @property
    def right(self) -> np.ndarray:
        """The subject's right: forward x up (-X in Blender's front view)."""
        return np.cross(self.forward, self.up)

    @staticmethod
    def blender_front() -> Frame:
        return Frame(np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))

    def rotated(self, rotation: np.ndarray) -> Frame:
        """The frame carried by a rotation matrix (3, 3) acting on column vectors."""
        r = np.asarray(rotation, dtype=np.float64)
        return Frame(r @ self.forward, r @ self.up)


def backward_area_fraction(mesh: TriMesh, frame: Frame) -> float:
    """Share of the surface area whose normal faces backwards (> 60 degrees from forward
    turned around): near 0 for a face mask, large for a whole head."""
    cos = mesh.face_normals @ frame.forward
    return float(mesh.face_areas[cos < -0.5].sum() / max(mesh.total_area, 1e-300))


def estimate_frame(mesh: TriMesh, hint: Frame | None = None) -> Frame:
    """Frame of an open face mesh: forward = area-weighted mean normal, up = the hint's up
    made orthogonal. For a whole head (normals cancel out) the hint is returned."""
    hint = Frame.blender_front() if hint is None else hint
    n = (mesh.face_normals * mesh.face_areas[:, None]).sum(axis=0) / max(mesh.total_area, 1e-300)
    if np.linalg.norm(n) < 0.3 or backward_area_fraction(mesh, Frame(n, hint.up)) > 0.1:
        return hint
    up = hint.up if abs(hint.up @ n) < 0.9 * np.linalg.norm(n) else hint.forward
    return Frame(n, up)


def smoothed_height(mesh: TriMesh, frame: Frame, radius: float) -> np.ndarray:
    """(V,) forward coordinate (mm) averaged over about `radius` mm: uniform-Laplacian
    diffusion for (radius / mean edge)^2 iterations (each a sparse mat-vec)."""
    h = mesh.vertices @ frame.forward
    steps = int(np.clip(np.ceil((radius / max(mesh.mean_edge_length, 1e-300)) ** 2), 0, 400))
    adj = mesh.adjacency.astype(np.float64)
    deg = np.asarray(adj.sum(axis=1)).ravel() + 1.0
    for _ in range(steps):  # iterations of a whole-mesh sparse product, not per vertex
        h = (h + adj @ h) / deg
    return h


def find_nose_tip(mesh: TriMesh, frame: Frame, *, central_fraction: float = 0.2,
                  smooth_fraction: float = 0.01) -> int:
    """Vertex index of the nose tip: the most forward point of the smoothed surface, among
    vertices of the largest component within `central_fraction` of the lateral extent from
    the midline and away from the boundary."""
    lab = mesh.vertex_component
    area_per_comp = np.bincount(lab, mesh.vertex_areas)
    main = lab == np.argmax(area_per_comp)
    p = mesh.vertices
    lateral = p @ frame.right
    centre = np.average(lateral[main], weights=mesh.vertex_areas[main] + 1e-300)
    width = np.ptp(lateral[main])
    ok = main & (np.abs(lateral - centre) <= central_fraction * width)
    if mesh.boundary_vertex_mask.any():  # not on or next to the rim (cut edges spike)
        near_rim = mesh.boundary_vertex_mask.copy()
        for _ in range(2):
            near_rim = near_rim | (mesh.adjacency @ near_rim.astype(np.int8) > 0)
        ok &= ~near_rim
    if not ok.any():
        raise MeshError("No candidate nose-tip vertices: set the nose tip manually.")
    radius = smooth_fraction * width
    h = smoothed_height(mesh, frame, radius)
    cand = np.flatnonzero(ok)
    peak = _argmax_stable(cand, h[cand], mesh.bbox_diagonal)
    # the smoothed peak locates the tip; the most forward vertex right there is the tip
    near = cand[np.linalg.norm(p[cand] - p[peak], axis=1) <= radius]
    return _argmax_stable(near, p[near] @ frame.forward, mesh.bbox_diagonal)


def _argmax_stable(idx: np.ndarray, values: np.ndarray, scale: float) -> int:
    """The index with the largest value; ties (within rounding, 1e-9 x scale) go to the
    smallest index, so a rotated copy of a mesh picks the same vertex."""
    top = values >= values.max() - 1e-9 * scale
    return int(idx[top].min())


def refine_nose_tip(mesh: TriMesh, frame: Frame, vertex: int, radius: float | None = None
                    ) -> SurfacePoints:
    """The nose tip as a surface point (1,) between vertices: the apex of a quadratic
    height h(u, v) (forward coordinate over the right/up plane) fitted to the vertices
    within `radius` mm of `vertex` (default 4 mean edge lengths), snapped to the surface.
    A vertex-only tip jumps by an edge between two near-equal vertices (after remeshing or
    a little noise) and takes the whole network with it; the apex moves smoothly."""
    p = mesh.vertices
    r = 4.0 * mesh.mean_edge_length if radius is None else radius
    near = np.flatnonzero(np.linalg.norm(p - p[vertex], axis=1) <= r)
    if near.size < 8:
        return SurfacePoints.at_vertices(mesh, [vertex])
    d = p[near] - p[vertex]
    u, v, h = d @ frame.right, d @ frame.up, d @ frame.forward
    a = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)
    c, *_ = np.linalg.lstsq(a, h, rcond=None)
    hess = np.array([[2 * c[0], c[1]], [c[1], 2 * c[2]]])
    if np.any(np.linalg.eigvalsh(hess) >= 0):  # not a peak: keep the vertex
        return SurfacePoints.at_vertices(mesh, [vertex])
    uv = np.linalg.solve(hess, -c[3:5])
    if np.hypot(*uv) > r:
        return SurfacePoints.at_vertices(mesh, [vertex])
    hh = c[:5] @ [uv[0] ** 2, uv[0] * uv[1], uv[1] ** 2, uv[0], uv[1]] + c[5]
    apex = p[vertex] + uv[0] * frame.right + uv[1] * frame.up + hh * frame.forward
    return snap_point(mesh, apex)


def snap_point(mesh: TriMesh, point: np.ndarray) -> SurfacePoints:
    """The surface point (1,) closest to `point` (3,) mm."""
    pts, _ = closest_points(mesh, np.asarray(point, dtype=np.float64).reshape(1, 3))
    return pts


def as_source(mesh: TriMesh, where: int | np.ndarray | SurfacePoints) -> SurfacePoints:
    """A single surface point from a vertex index, an xyz point (snapped) or SurfacePoints."""
    if isinstance(where, SurfacePoints):
        if len(where) != 1:
            raise ValueError("give exactly one point")
        return where
    arr = np.asarray(where)
    if arr.ndim == 0:
        v = int(arr)
        if not 0 <= v < mesh.n_vertices:
            raise ValueError(f"vertex {v} is out of range 0..{mesh.n_vertices - 1}")
        return SurfacePoints.at_vertices(mesh, [v])
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError("a point must be three finite coordinates (mm)")
    return snap_point(mesh, arr)


def tangent_normal(mesh: TriMesh, point: SurfacePoints, radius: float) -> np.ndarray:
    """(3,) unit outward normal averaged over the faces within `radius` mm of the point."""
    x = point.xyz(mesh)[0]
    # a face whose centroid is within radius has every corner within radius + its longest
    # edge: only those faces' centroids are computed (a small patch of a large mesh)
    reach = radius + float(mesh.edge_lengths.max())
    d2 = np.einsum("vc,vc->v", mesh.vertices - x, mesh.vertices - x)
    cand = np.flatnonzero((d2 <= reach * reach)[mesh.faces].any(axis=1))
    cen = mesh.vertices[mesh.faces[cand]].mean(axis=1)
    near = np.union1d(cand[np.linalg.norm(cen - x, axis=1) <= radius], point.face[:1])
    n = (mesh.face_normals[near] * mesh.face_areas[near, None]).sum(axis=0)
    return n / np.linalg.norm(n)


def find_mid_brow(mesh: TriMesh, nose_tip: SurfacePoints, frame: Frame) -> np.ndarray:
    """(3,) mm: glabella estimated on the midline above the nose tip.

    The midline profile is the mesh cut by the sagittal plane through the nose tip; going
    up from the tip, the nasion is its deepest point 15-50 % of the face width above the
    tip, and the mid-brow point is the most forward point of the profile in the next 20 %.
    Without a clear nasion (a flat or cut-off profile) it falls back to the profile point
    40 % of the width above the tip.
    """
    o = nose_tip.xyz(mesh)[0]
    side = (mesh.vertices - o) @ frame.right
    width = np.ptp(mesh.vertices @ frame.right)
    pieces = iso_lines(mesh, side, 0.0)
    if not pieces:
        raise MeshError("The midline plane misses the mesh: set the mid-brow point manually.")
    pts = np.vstack([p.xyz for p in pieces])
    up = (pts - o) @ frame.up
    depth = (pts - o) @ frame.forward
    sel = (up > 0.1 * width) & (up < 0.75 * width)
    if not sel.any():
        raise MeshError("The face has no midline above the nose tip: set the mid-brow point "
                        "manually.")
    # profile: the front-most slice point in each height bin
    pts, up, depth = pts[sel], up[sel], depth[sel]
    bins = np.floor(up / (1.5 * mesh.mean_edge_length)).astype(np.int64)
    order = np.lexsort((-depth, bins))
    first = np.r_[True, bins[order][1:] != bins[order][:-1]]
    prof = order[first]  # one point per bin, sorted by height
    h, f = up[prof], depth[prof]

    win = np.flatnonzero((h >= 0.15 * width) & (h <= 0.5 * width))
    if win.size >= 3:
        k = win[np.argmin(f[win])]  # nasion
        above = np.flatnonzero((h > h[k]) & (h <= h[k] + 0.2 * width))
        if win[0] < k < win[-1] and above.size and f[above].max() > f[k]:
            return pts[prof[above[np.argmax(f[above])]]]
    return pts[prof[np.argmin(np.abs(h - 0.4 * width))]]


def crop_by_radius(mesh: TriMesh, nose_tip: SurfacePoints, radius: float,
                   solver: HeatGeodesics | None = None) -> Repaired:
    """Keep the faces within geodesic `radius` mm of the nose tip (the piece holding it)."""
    solver = HeatGeodesics(mesh) if solver is None else solver
    d = solver.distance(nose_tip)
    keep = (d[mesh.faces] <= radius).all(axis=1)
    return _piece_holding(mesh, keep, nose_tip)


def crop_by_plane(mesh: TriMesh, nose_tip: SurfacePoints, frame: Frame, depth: float
                  ) -> Repaired:
    """Keep the faces less than `depth` mm behind the nose tip along `forward`."""
    o = nose_tip.xyz(mesh)[0]
    behind = (o - mesh.vertices) @ frame.forward
    keep = (behind[mesh.faces] <= depth).all(axis=1)
    return _piece_holding(mesh, keep, nose_tip)


def _piece_holding(mesh: TriMesh, keep: np.ndarray, nose_tip: SurfacePoints) -> Repaired:
    keep = keep.copy()
    keep[nose_tip.face[0]] = True
    r = submesh(mesh, keep)
    corner = mesh.faces[nose_tip.face[0], 0]
    local = int(np.flatnonzero(r.vertex_map == corner)[0])
    piece = keep_component(r.mesh, local)
    out = Repaired(piece.mesh, r.vertex_map[piece.vertex_map], r.face_map[piece.face_map])
    if not out.mesh.boundary_loops:
        raise MeshError("The cropped face has no boundary; use a smaller crop radius.")
    return out


@dataclass(frozen=True)
class FaceSetup:
    """A face ready for geodesic work.

    mesh: the cleaned (and, for a whole head, cropped) open face; vertex_map (V,) index of
    each of its vertices in the input mesh; frame; nose_tip: SurfacePoints (1,) on `mesh`;
    mid_brow: (3,) mm; cropped: whether the input was cut down to its face.
    """

    mesh: TriMesh
    vertex_map: np.ndarray
    frame: Frame
    nose_tip: SurfacePoints
    mid_brow: np.ndarray
    cropped: bool


#: Plausible width (mm) of a face or head across, left to right.
FACE_WIDTH_MM = (60.0, 400.0)


def check_size(mesh: TriMesh, frame: Frame) -> None:
    """Raise MeshError when the mesh is too small or too large to be a face or head in
    millimetres (its coordinates after any unit conversion), naming the likely mistake."""
    width = float(np.ptp(mesh.vertices @ frame.right))
    lo, hi = FACE_WIDTH_MM
    if lo <= width <= hi:
        return
    units = (("metres", 1000.0), ("decimetres", 100.0), ("centimetres", 10.0),
             ("inches", 25.4))
    if width < lo:
        guess = next((name for name, f in units if lo <= width * f <= hi), None)
        hint = f"; its numbers look like {guess}" if guess else ""
    else:
        guess = next((name for name, f in units if lo <= width / f <= hi), None)
        hint = f"; its numbers look like millimetres read as {guess}" if guess else ""
    raise MeshError(f"The surface is {width:.3g} mm wide at the units given, not a face "
                    f"({lo:.0f}-{hi:.0f} mm){hint}: give its real units (--units, or Scene > "
                    "Units > Unit Scale in Blender).")


def check_facing(mesh: TriMesh, nose_tip: SurfacePoints, frame: Frame) -> None:
    """Raise MeshError when the surface at the automatic nose tip does not face forward:
    the face is turned away from -Y (Blender's front view)."""
    n = tangent_normal(mesh, nose_tip, 5.0 * mesh.mean_edge_length)
    if n @ frame.forward < 0.3:
        raise MeshError("The most forward point found does not face forward, so the face does "
                        "not look toward -Y (Blender's front view): rotate the mesh, or set "
                        "the frame or the nose tip by hand.")


#: Default crop radius for whole heads, as a fraction of the head's lateral extent
#: (about 100 mm from the nose tip on an adult head: ear to ear, brow to under the chin).
CROP_FRACTION = 0.65


def prepare_face(mesh: TriMesh, frame: Frame | None = None,
                 nose_tip: int | np.ndarray | None = None,
                 mid_brow: np.ndarray | None = None,
                 crop_radius: float | None = None, check_pose: bool = True) -> FaceSetup:
    """Clean a face or head mesh and find its landmarks.

    Repairs (weld, drop degenerate faces, keep the piece holding the nose tip), crops a
    whole head (no boundary, or much of it facing backwards) to the face within
    `crop_radius` mm of the nose tip (default CROP_FRACTION of the lateral extent), and
    finds the nose tip and mid-brow unless given (vertex index of the input mesh or xyz).
    check_pose: refuse meshes whose size says they are not in millimetres, or whose
    automatic nose tip does not face forward (see `check_size`, `check_facing`).
    """
    frame = Frame.blender_front() if frame is None else frame
    if isinstance(nose_tip, (int, np.integer)):
        if not 0 <= int(nose_tip) < mesh.n_vertices:
            raise ValueError(f"nose tip vertex {nose_tip} is out of range")
        tip_xyz = mesh.vertices[int(nose_tip)]
    else:
        tip_xyz = None if nose_tip is None else np.asarray(nose_tip, dtype=np.float64)
    keep = None
    if tip_xyz is not None:
        keep = int(np.argmin(np.linalg.norm(mesh.vertices - tip_xyz, axis=1)))
    rep = clean_for_geodesics(mesh, keep_vertex=keep)
    m = rep.mesh
    if check_pose:
        check_size(m, frame)
    if tip_xyz is not None:
        tip = as_source(m, tip_xyz)
    else:
        tip = refine_nose_tip(m, frame, find_nose_tip(m, frame))
        if check_pose:
            check_facing(m, tip, frame)

    is_head = not m.boundary_loops or backward_area_fraction(m, frame) > 0.1
    if is_head:
        width = np.ptp(m.vertices @ frame.right)
        radius = CROP_FRACTION * width if crop_radius is None else crop_radius
        cut = crop_by_radius(m, tip, radius)
        tip_xyz_now = tip.xyz(m)[0]
        rep = compose(rep, cut)
        m = rep.mesh
        tip = as_source(m, tip_xyz_now)
    elif crop_radius is not None:
        rep = compose(rep, crop_by_radius(m, tip, crop_radius))
        tip_xyz_now = tip.xyz(m)[0]
        m = rep.mesh
        tip = as_source(m, tip_xyz_now)
    brow = find_mid_brow(m, tip, frame) if mid_brow is None else np.asarray(mid_brow, float)
    return FaceSetup(m, rep.vertex_map, frame, tip, brow, bool(is_head or crop_radius))

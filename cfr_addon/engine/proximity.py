"""Closest points on a triangle mesh.

scipy has no point-to-triangle query, so the exact point-triangle step is written here
(vectorised over all query/candidate pairs); candidates are the faces around the k mesh
vertices nearest to each query point (scipy cKDTree), which finds the true closest point
whenever it lies on one of those faces (always, for the well-shaped meshes this engine
handles and k >= 8; a larger k costs time linearly).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .grouped import best_per_owner
from .mesh import SurfacePoints, TriMesh

#: query points per block: the block's candidate pairs (~30 each) stay in cache
_BLOCK = 4096


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                         ) -> np.ndarray:
    """Barycentric coordinates (N, 3) of the closest point on triangle (a, b, c) to p,
    all (N, 3) arrays."""
    return _closest_on_triangles(p, a, b, c)[0]


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("nc,nc->n", x, y)


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric coordinates (N, 3) of the closest points and their squared distances
    (N,) (for ranking candidates; subject to rounding when p is far off a small triangle).

    The foot of p on the triangle's plane when it lies inside the triangle, else the
    nearest of the closest points on the three edges. Every quantity is a dot product of
    ab, ac and ap, so it costs six of them per pair; zero-area and sliver triangles fall to
    their edges (half the time of Ericson's region tests, which also misjudge slivers)."""
    ab, ac, ap = b - a, c - a, p - a
    d00, d01, d11 = _dot(ab, ab), _dot(ab, ac), _dot(ac, ac)
    d20, d21, dpp = _dot(ap, ab), _dot(ap, ac), _dot(ap, ap)
    den = d00 * d11 - d01 * d01
    flat = den > 1e-12 * d00 * d11  # a proper triangle (not a sliver)
    safe = np.where(flat, den, 1.0)
    v = (d11 * d20 - d01 * d21) / safe
    w = (d00 * d21 - d01 * d20) / safe
    inside = flat & (v >= 0) & (w >= 0) & (v + w <= 1)

    def along(num: np.ndarray, length2: np.ndarray) -> np.ndarray:
        return np.clip(np.divide(num, length2, out=np.zeros_like(num), where=length2 > 0),
                       0.0, 1.0)

    # edges ab, ac and bc; x = a + r ab + s ac on each, |ap - x|^2 from the dot products
    d_bc = d00 - 2.0 * d01 + d11
    t = np.stack([along(d20, d00), along(d21, d11),
                  along(d21 - d20 - d01 + d00, d_bc)], axis=1)  # (N, 3)
    r = np.stack([t[:, 0], np.zeros_like(d00), 1.0 - t[:, 2]], axis=1)
    s = np.stack([np.zeros_like(d00), t[:, 1], t[:, 2]], axis=1)
    e = (dpp[:, None] - 2.0 * (r * d20[:, None] + s * d21[:, None])
         + r * r * d00[:, None] + 2.0 * r * s * d01[:, None] + s * s * d11[:, None])
    k = np.argmin(e, axis=1)
    rows = np.arange(len(p))
    rk, sk = r[rows, k], s[rows, k]
    bary = np.stack([1.0 - rk - sk, rk, sk], axis=1)
    dist2 = e[rows, k]
    bary[inside] = np.stack([1.0 - v[inside] - w[inside], v[inside], w[inside]], axis=1)
    dist2 = np.where(inside, dpp - (v * d20 + w * d21), dist2)
    return bary, np.maximum(dist2, 0.0)


class ClosestPoint:
    """Closest-point queries against one mesh (builds the vertex k-d tree once)."""

    def __init__(self, mesh: TriMesh, k: int = 8):
        self.mesh = mesh
        self.k = int(min(k, mesh.n_vertices))
        self._tree = cKDTree(mesh.vertices)

    def moved(self, vertices: np.ndarray) -> ClosestPoint:
        """The same topology with new vertex positions (V, 3): reuses the face incidence,
        rebuilds only the k-d tree (for fitting loops that move a template)."""
        new = ClosestPoint.__new__(ClosestPoint)
        mesh = self.mesh.with_vertices(vertices)
        mesh.__dict__["vertex_faces"] = self.mesh.vertex_faces  # same faces, same incidence
        new.mesh, new.k, new._tree = mesh, self.k, cKDTree(mesh.vertices)
        return new

    def query(self, points: np.ndarray) -> tuple[SurfacePoints, np.ndarray]:
        """Closest surface points (K,) to `points` (K, 3) mm and their distances (K,) mm."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        face = np.empty(len(q), dtype=np.int64)
        bary = np.empty((len(q), 3))
        dist = np.empty(len(q))
        for lo in range(0, len(q), _BLOCK):  # blocks keep the temporaries in cache
            sl = slice(lo, lo + _BLOCK)
            face[sl], bary[sl], dist[sl] = self._query_block(q[sl])
        return SurfacePoints(face, bary), dist

    def _query_block(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mesh = self.mesh
        k = self.k
        _, nv = self._tree.query(q, k=k)
        nv = nv.reshape(len(q), k)
        vf = mesh.vertex_faces
        # candidate faces of every query: faces around its k nearest vertices
        flat = nv.ravel()
        start, count = vf.indptr[flat], np.diff(vf.indptr)[flat]
        pair_v = np.repeat(np.arange(flat.size), count)
        offset = np.arange(pair_v.size) - np.repeat(np.cumsum(count) - count, count)
        cand = vf.indices[start[pair_v] + offset]
        # a face around several of the k vertices is tested once (40 % fewer pairs)
        key = np.unique((pair_v // k) * mesh.n_faces + cand)  # sorted by query
        owner, cand = np.divmod(key, mesh.n_faces)
        if np.any(np.bincount(owner, minlength=len(q)) == 0):
            raise ValueError("The mesh has vertices without faces; remove them first.")
        corners = mesh.faces[cand]
        tri = mesh.vertices[corners]
        bary, d2 = _closest_on_triangles(q[owner], tri[:, 0], tri[:, 1], tri[:, 2])
        best = best_per_owner(owner, -d2, len(q))  # the nearest
        xyz = np.einsum("nj,njc->nc", bary[best], tri[best])
        return cand[best], bary[best], np.linalg.norm(xyz - q, axis=1)


def closest_points(mesh: TriMesh, points: np.ndarray, k: int = 8
                   ) -> tuple[SurfacePoints, np.ndarray]:
    """One-off closest-point query; see `ClosestPoint`."""
    return ClosestPoint(mesh, k).query(points)


class LocalClosest:
    """Closest points near a previous answer on a mesh whose vertices move but whose
    topology does not (fitting loops): candidates are the faces sharing a vertex with the
    previous closest face or its neighbours (two face rings), so no k-d tree is rebuilt
    per step."""

    def __init__(self, faces: np.ndarray, n_vertices: int, rings: int = 2):
        f = np.asarray(faces, dtype=np.int64)
        nf = len(f)
        vf = sp.csr_matrix((np.ones(f.size), (f.ravel(), np.repeat(np.arange(nf), 3))),
                           shape=(n_vertices, nf))
        ring = (vf.T @ vf).astype(bool).tocsr()
        near = ring
        for _ in range(rings - 1):
            near = (near @ ring).astype(bool).tocsr()
        self.faces = f
        self._near = near

    def query(self, vertices: np.ndarray, points: np.ndarray, previous: np.ndarray
              ) -> tuple[SurfacePoints, np.ndarray]:
        """Closest points (K,) to points (K, 3) among faces near `previous` (K,) faces."""
        near = self._near
        start, count = near.indptr[previous], np.diff(near.indptr)[previous]
        owner = np.repeat(np.arange(len(previous)), count)
        offset = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
        cand = near.indices[start[owner] + offset]
        tri = vertices[self.faces[cand]]
        pts = np.asarray(points, dtype=np.float64)
        bary, d2 = _closest_on_triangles(pts[owner], tri[:, 0], tri[:, 1], tri[:, 2])
        best = best_per_owner(owner, -d2, len(previous))  # a face is in its own ring
        xyz = np.einsum("nj,njc->nc", bary[best], tri[best])
        return SurfacePoints(cand[best], bary[best]), np.linalg.norm(xyz - pts, axis=1)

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

from .mesh import SurfacePoints, TriMesh


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                         ) -> np.ndarray:
    """Barycentric coordinates (N, 3) of the closest point on triangle (a, b, c) to p,
    all (N, 3) arrays (Ericson, Real-Time Collision Detection, 5.1.5, vectorised)."""
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1 = np.einsum("nc,nc->n", ab, ap)
    d2 = np.einsum("nc,nc->n", ac, ap)
    d3 = np.einsum("nc,nc->n", ab, bp)
    d4 = np.einsum("nc,nc->n", ac, bp)
    d5 = np.einsum("nc,nc->n", ab, cp)
    d6 = np.einsum("nc,nc->n", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    out = np.empty((n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v, w = vb / den, vc / den
        out[:] = np.stack([1 - v - w, v, w], axis=1)  # inside the face
        # regions in reverse order of Ericson's tests, so earlier tests win
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out[m] = np.stack([np.zeros(m.sum()), 1 - t[m], t[m]], axis=1)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = d2 / (d2 - d6)
        out[m] = np.stack([1 - t[m], np.zeros(m.sum()), t[m]], axis=1)
        m = (d6 >= 0) & (d5 <= d6)
        out[m] = [0.0, 0.0, 1.0]
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = d1 / (d1 - d3)
        out[m] = np.stack([1 - t[m], t[m], np.zeros(m.sum())], axis=1)
        m = (d3 >= 0) & (d4 <= d3)
        out[m] = [0.0, 1.0, 0.0]
        m = (d1 <= 0) & (d2 <= 0)
        out[m] = [1.0, 0.0, 0.0]
    bad = ~np.isfinite(out).all(axis=1)  # zero-area triangle: nearest corner
    if bad.any():
        dist = np.stack([np.linalg.norm(p[bad] - x[bad], axis=1) for x in (a, b, c)], axis=1)
        out[bad] = np.eye(3)[np.argmin(dist, axis=1)]
    return out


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
        mesh = self.mesh
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        _, nv = self._tree.query(q, k=self.k)
        nv = nv.reshape(len(q), -1)
        vf = mesh.vertex_faces
        # candidate faces of every query: faces around its k nearest vertices
        flat = nv.ravel()
        start, count = vf.indptr[flat], np.diff(vf.indptr)[flat]
        owner_v = np.repeat(np.arange(flat.size), count)
        offset = np.arange(owner_v.size) - np.repeat(np.cumsum(count) - count, count)
        cand = vf.indices[start[owner_v] + offset]
        owner = owner_v // nv.shape[1]
        tri = mesh.vertices[mesh.faces[cand]]
        bary = closest_on_triangles(q[owner], tri[:, 0], tri[:, 1], tri[:, 2])
        xyz = np.einsum("nj,njc->nc", bary, tri)
        d = np.linalg.norm(xyz - q[owner], axis=1)
        order = np.lexsort((d, owner))
        first = np.r_[True, owner[order][1:] != owner[order][:-1]]
        best = order[first]
        return SurfacePoints(cand[best], bary[best]), d[best]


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
        q = np.asarray(points)[owner]
        bary = closest_on_triangles(q, tri[:, 0], tri[:, 1], tri[:, 2])
        d = np.linalg.norm(np.einsum("nj,njc->nc", bary, tri) - q, axis=1)
        order = np.lexsort((d, owner))
        first = np.r_[True, owner[order][1:] != owner[order][:-1]]
        best = order[first]
        return SurfacePoints(cand[best], bary[best]), d[best]

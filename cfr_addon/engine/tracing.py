"""Geodesic paths by steepest descent of a distance field, and iso-geodesics.

Paths: from any surface point, walk down the piecewise-linear distance field phi across
triangles: inside a face along -grad phi, across edges into the next face, through
vertices (choosing the steepest way on), and along an edge when both faces beside it point
into it (a valley) or when the edge is the mesh boundary and the field points outward. A
path ends when it enters a face touching the source, with the straight segment to the
source. All paths of a call advance together, one step per iteration, in numpy; the loop is
over steps, never over vertices or faces.

If descent ever stalls (a spurious local minimum of an approximate field), the path
finishes along the mesh-edge shortest-path tree to the source and reports how many edges
it took that way (`GeodesicPath.fallback_edges`); this never happens on the test meshes.

Iso-geodesics: marching triangles on phi, chained into ordered polylines with the region
phi < level on the left (counter-clockwise around the source seen from outside).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import solve_banded
from scipy.sparse.csgraph import dijkstra

from .chains import order_chains
from .geodesic import DistanceField
from .grouped import best_per_owner
from .mesh import NEXT, PREV, SurfacePoints, TriMesh
from .operators import barycentric_gradients

_EPS_BARY = 1e-9  # barycentric tolerance: a coordinate below this is on the edge
_SNAP = 1e-7  # a coordinate above 1 - this is at the vertex


@dataclass(frozen=True)
class GeodesicPath:
    """One traced path, ordered from its start to the source.

    xyz (K, 3) mm; distance (K,) field value at each point (non-increasing); faces (K-1,)
    the face each segment lies in; length in mm; fallback_edges: mesh edges taken by the
    shortest-path fallback (0 when descent reached the source on its own).
    """

    xyz: np.ndarray
    distance: np.ndarray
    faces: np.ndarray
    length: float
    fallback_edges: int

    def points_at(self, mesh: TriMesh, values: np.ndarray) -> tuple[np.ndarray, SurfacePoints]:
        """Where the path first reaches each field value in `values` (N,), walking from the
        start: (N, 3) xyz and their SurfacePoints. Values above the start or below 0 clip."""
        d = np.minimum.accumulate(self.distance)  # guard against rounding-level rises
        vals = np.clip(np.asarray(values, dtype=np.float64), d[-1], d[0])
        # d is non-increasing: search on -d
        k = np.searchsorted(-d, -vals, side="left")
        k = np.clip(k, 1, len(d) - 1)
        d0, d1 = d[k - 1], d[k]
        span = d0 - d1
        t = np.divide(d0 - vals, span, out=np.zeros_like(vals), where=span > 0)
        xyz = self.xyz[k - 1] + t[:, None] * (self.xyz[k] - self.xyz[k - 1])
        face = self.faces[k - 1]
        return xyz, SurfacePoints(face, barycentric_coordinates(mesh, face, xyz))


@dataclass(frozen=True)
class IsoLine:
    """One connected piece of an iso-geodesic: ordered points on mesh edges.

    points (K,) SurfacePoints, xyz (K, 3) mm, closed: True for a loop, False when it ends on
    the boundary. Walking along it, the region nearer the source is on the left."""

    points: SurfacePoints
    xyz: np.ndarray
    closed: bool

    @property
    def length(self) -> float:
        p = np.vstack([self.xyz, self.xyz[:1]]) if self.closed else self.xyz
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def barycentric_coordinates(mesh: TriMesh, face: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(K, 3) barycentric coordinates of points xyz (K, 3) projected into faces (K,),
    clipped to the triangle and renormalised."""
    p = mesh.vertices[mesh.faces[face]]
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    v0, v1, v2 = b - a, c - a, xyz - a
    d00 = np.einsum("kc,kc->k", v0, v0)
    d01 = np.einsum("kc,kc->k", v0, v1)
    d11 = np.einsum("kc,kc->k", v1, v1)
    d20 = np.einsum("kc,kc->k", v2, v0)
    d21 = np.einsum("kc,kc->k", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1.0 - v - w, v, w], axis=1)
    bary = np.clip(bary, 0.0, None)
    return bary / bary.sum(axis=1, keepdims=True)


def _ragged_gather(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For CSR rows `rows` (K,), the flat positions of their entries and the row owner
    (index into `rows`) of each, without a Python loop."""
    start = indptr[rows]
    count = indptr[rows + 1] - start
    owner = np.repeat(np.arange(rows.size), count)
    offset = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    return start[owner] + offset, owner


def _to_opposite_edge(corner: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """(K, 3) barycentric coordinates where a straight move from each face's `corner` (K,)
    with barycentric rates (K, 3) (rate at the corner < 0) meets the opposite edge."""
    r = np.arange(corner.size)
    step = 1.0 / -rates[r, corner]
    b = np.zeros((corner.size, 3))
    b[r, corner] = 1.0
    b = np.clip(b + step[:, None] * rates, 0.0, None)
    b[r, corner] = 0.0
    return b / b.sum(axis=1, keepdims=True)


class PathTracer:
    """Traces geodesic paths down one distance field on one mesh (precomputes per-face
    descent rates once; `trace` then takes any number of start points)."""

    def __init__(self, mesh: TriMesh, field: DistanceField):
        self.mesh = mesh
        self.phi = np.asarray(field.values, dtype=np.float64)
        self.sources = field.sources
        f = mesh.faces
        grads = barycentric_gradients(mesh)
        phi_f = np.where(np.isfinite(self.phi), self.phi, 0.0)[f]
        descent = -np.einsum("fk,fkc->fc", phi_f, grads)  # -grad phi per face
        self.descent = descent
        self.grads = grads
        self.rate = np.linalg.norm(descent, axis=1)  # descent per mm inside the face
        self.dbary = np.einsum("fkc,fc->fk", grads, descent)  # d(bary)/d(step) per face
        # faces in which a path may finish, and the source each one leads to
        self.finish_source = np.full(mesh.n_faces, -1, dtype=np.int64)
        src = self.sources
        is_vertex = src.bary.max(axis=1) > 1.0 - _SNAP
        vf = mesh.vertex_faces
        for_vertex = np.flatnonzero(is_vertex)
        if for_vertex.size:
            v = mesh.faces[src.face[for_vertex], src.bary[for_vertex].argmax(axis=1)]
            pos, owner = _ragged_gather(vf.indptr, v)
            self.finish_source[vf.indices[pos]] = for_vertex[owner]
        pt = np.flatnonzero(~is_vertex)
        self.finish_source[src.face[pt]] = pt
        self.source_xyz = src.xyz(mesh)
        self._edge_keys = mesh.edges[:, 0] * mesh.n_vertices + mesh.edges[:, 1]
        self._tree: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ public
    def trace(self, starts: SurfacePoints, max_steps: int | None = None,
              straighten: bool = True) -> list[GeodesicPath]:
        """Paths from each start point (K,) down to the source; with `straighten`, each is
        then pulled taut within the strip of faces it crosses (`straighten_paths`)."""
        mesh = self.mesh
        k = len(starts)
        if max_steps is None:
            max_steps = 20 * int(np.sqrt(mesh.n_faces)) + 200
        face = starts.face.copy()
        bary = starts.bary.copy()
        vert = np.full(k, -1, dtype=np.int64)
        at_v = bary.max(axis=1) > 1.0 - _SNAP
        vert[at_v] = mesh.faces[face[at_v], bary[at_v].argmax(axis=1)]
        active = np.ones(k, dtype=bool)
        stall = np.zeros(k, dtype=np.int64)
        last_phi = self._phi_at(face, bary)
        fallback = np.zeros(k, dtype=np.int64)

        rec_pid = [np.arange(k)]
        rec_xyz = [SurfacePoints(face, bary).xyz(mesh)]
        rec_face = [np.full(k, -1, dtype=np.int64)]
        stuck = np.zeros(k, dtype=bool)

        for _ in range(max_steps):
            done = active & self._finished(face, vert)
            active &= ~done
            if not active.any():
                break
            idx = np.flatnonzero(active)
            new_face, new_bary, new_vert, seg_face, moved, dead = self._step(
                face[idx], bary[idx], vert[idx])
            face[idx], bary[idx], vert[idx] = new_face, new_bary, new_vert
            rec = idx[moved]
            if rec.size:
                rec_pid.append(rec)
                rec_xyz.append(SurfacePoints(face[rec], bary[rec]).xyz(mesh))
                rec_face.append(seg_face[moved])
            phi_now = self._phi_at(face[idx], bary[idx])
            progress = phi_now < last_phi[idx] - 1e-12 * max(1.0, float(last_phi[idx].max()))
            stall[idx] = np.where(progress, 0, stall[idx] + 1)
            last_phi[idx] = np.minimum(last_phi[idx], phi_now)
            gave_up = idx[dead | (stall[idx] > 8)]
            stuck[gave_up] = True
            active[gave_up] = False
        stuck |= active  # ran out of steps

        # shortest-path fallback for the (rare) stalled paths
        end_src = self._end_source(face, vert)
        if stuck.any():
            sidx = np.flatnonzero(stuck)
            walks, src_of = self._fallback(face[sidx], bary[sidx], vert[sidx])
            for j, (pts_xyz, segs) in zip(sidx, walks, strict=True):
                rec_pid.append(np.full(len(pts_xyz), j))
                rec_xyz.append(pts_xyz)
                rec_face.append(segs)
                fallback[j] = len(pts_xyz) - 1
            end_src[sidx] = src_of
            face[sidx] = self.sources.face[src_of]
            vert[sidx] = -1

        # finishing segment to the source point
        rec_pid.append(np.arange(k))
        rec_xyz.append(self.source_xyz[end_src])
        rec_face.append(self._finish_face(face, vert, end_src))

        paths = self._assemble(k, rec_pid, rec_xyz, rec_face, fallback, starts.face)
        return straighten_paths(mesh, paths, self.phi) if straighten else paths

    # --------------------------------------------------------------- stepping
    def _phi_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        return np.einsum("kj,kj->k", bary, self.phi[self.mesh.faces[face]])

    def _finished(self, face: np.ndarray, vert: np.ndarray) -> np.ndarray:
        fin = self.finish_source[face] >= 0
        v = vert >= 0
        if v.any():
            vf = self.mesh.vertex_faces
            pos, owner = _ragged_gather(vf.indptr, vert[v])
            hit = np.zeros(v.sum(), dtype=bool)
            np.logical_or.at(hit, owner, self.finish_source[vf.indices[pos]] >= 0)
            fin[np.flatnonzero(v)] |= hit
        return fin

    def _step(self, face, bary, vert):
        """Advance each path once. Returns new (face, bary, vert), the face the segment
        lies in, whether a point was recorded, and whether the path is dead (no descent)."""
        n = face.size
        seg_face = face.copy()
        moved = np.zeros(n, dtype=bool)
        dead = np.zeros(n, dtype=bool)
        face, bary, vert = face.copy(), bary.copy(), vert.copy()

        on_v = vert >= 0
        if on_v.any():
            i = np.flatnonzero(on_v)
            f2, b2, v2, s2, ok = self._vertex_step(vert[i])
            face[i], bary[i], vert[i], seg_face[i] = f2, b2, v2, s2
            moved[i] = ok
            dead[i] = ~ok
        in_f = ~on_v
        if in_f.any():
            i = np.flatnonzero(in_f)
            f2, b2, v2, s2, m2, d2 = self._face_step(face[i], bary[i])
            face[i], bary[i], vert[i], seg_face[i] = f2, b2, v2, s2
            moved[i] = m2
            dead[i] = d2
        return face, bary, vert, seg_face, moved, dead

    def _vertex_step(self, v: np.ndarray):
        """From vertices v (K,): into the face whose descent direction lies in its wedge
        at v (moving straight to the opposite edge), or along the steepest descending
        edge, whichever descends faster."""
        mesh = self.mesh
        k = v.size
        vf = mesh.vertex_faces
        pos, owner = _ragged_gather(vf.indptr, v)
        fids = vf.indices[pos]
        corner = np.argmax(mesh.faces[fids] == v[owner, None], axis=1)
        db = self.dbary[fids]
        t = np.arange(fids.size)
        dbc = db[t, corner]
        lim = 1e-9 * np.abs(dbc)
        feasible = (dbc < 0) & (db[t, NEXT[corner]] >= -lim) & (db[t, PREV[corner]] >= -lim)
        face_score = np.where(feasible, self.rate[fids], -np.inf)
        best_f = best_per_owner(owner, face_score, k)

        adj = mesh.adjacency
        epos, eowner = _ragged_gather(adj.indptr, v)
        nb = adj.indices[epos]
        vec = mesh.vertices[nb] - mesh.vertices[v[eowner]]
        ln = np.linalg.norm(vec, axis=1)
        drop = self.phi[v[eowner]] - self.phi[nb]
        edge_score = np.where((drop > 0) & (ln > 0), drop / np.where(ln > 0, ln, 1.0), -np.inf)
        best_e = best_per_owner(eowner, edge_score, k)

        fs = np.where(best_f >= 0, face_score[np.maximum(best_f, 0)], -np.inf)
        es = np.where(best_e >= 0, edge_score[np.maximum(best_e, 0)], -np.inf)
        use_face = np.isfinite(fs) & (fs >= es)
        use_edge = ~use_face & np.isfinite(es)
        ok = use_face | use_edge

        out_face = np.zeros(k, dtype=np.int64)
        out_bary = np.zeros((k, 3))
        out_vert = np.full(k, -1, dtype=np.int64)
        seg = np.zeros(k, dtype=np.int64)

        i = np.flatnonzero(use_face)
        if i.size:
            sel = best_f[i]
            f, c = fids[sel], corner[sel]
            seg[i] = f
            out_face[i], out_bary[i], out_vert[i] = self._cross_edge(
                f, _to_opposite_edge(c, db[sel]), c)
        j = np.flatnonzero(use_edge)
        if j.size:
            u = nb[best_e[j]]
            seg[j] = self._face_of_edge(v[j], u)
            out_vert[j] = u
            out_face[j], out_bary[j] = self._vertex_point(u)
        stuck = np.flatnonzero(~ok)
        if stuck.size:
            # No way down from these vertices in the piecewise-linear field (it happens at
            # rim vertices of holes, where the exact field dips between two vertices).
            # Step along the vertex's averaged descent direction instead.
            nf, nb2, nv, sg, moved = self._average_direction_step(
                v[stuck], fids, owner, corner, nb, eowner, vec, ln, np.flatnonzero(~ok))
            out_face[stuck], out_bary[stuck], out_vert[stuck], seg[stuck] = nf, nb2, nv, sg
            ok[stuck] = moved
        return out_face, out_bary, out_vert, seg, ok

    def _average_direction_step(self, v, fids, owner, corner, nb, eowner, vec, ln, which):
        """For vertices v (K,) (rows `which` of the gathered candidates): move along the
        area-weighted mean of the incident faces' descent directions, into the face whose
        wedge holds it, or along the boundary edge closest to it."""
        k = v.size
        sel = np.isin(owner, which)
        o = np.searchsorted(which, owner[sel])
        f, c = fids[sel], corner[sel]
        w = np.zeros((k, 3))
        for ax in range(3):
            w[:, ax] = np.bincount(o, self.descent[f, ax] * self.mesh.face_areas[f], k)
        db = np.einsum("tkc,tc->tk", self.grads[f], w[o])
        t = np.arange(f.size)
        dbc = db[t, c]
        lim = 1e-9 * np.abs(dbc)
        inside = (dbc < 0) & (db[t, NEXT[c]] >= -lim) & (db[t, PREV[c]] >= -lim)
        best_f = best_per_owner(o, inside.astype(np.float64), k)
        out_face, out_bary = self._vertex_point(v)
        out_vert = v.copy()
        seg = out_face.copy()
        moved = np.zeros(k, dtype=bool)
        i = np.flatnonzero(best_f >= 0)
        i = i[inside[best_f[i]]]
        if i.size:
            sl = best_f[i]
            ff, cc = f[sl], c[sl]
            seg[i] = ff
            out_face[i], out_bary[i], out_vert[i] = self._cross_edge(
                ff, _to_opposite_edge(cc, db[sl]), cc)
            moved[i] = True
        rest = np.flatnonzero(~moved)
        if rest.size:  # direction leaves the surface: follow the boundary edge nearest to it
            esel = np.isin(eowner, which[rest])
            eo = np.searchsorted(which[rest], eowner[esel])
            u = nb[esel]
            bnd = self.mesh.boundary_vertex_mask[u] & self.mesh.boundary_vertex_mask[v[rest][eo]]
            cosang = np.einsum("tc,tc->t", vec[esel], w[rest][eo]) / np.maximum(ln[esel], 1e-300)
            score = np.where(bnd & (cosang > 0), cosang, -np.inf)
            best_e = best_per_owner(eo, score, rest.size)
            go = np.flatnonzero(best_e >= 0)
            go = go[np.isfinite(score[best_e[go]])]
            if go.size:
                uu = u[best_e[go]]
                j = rest[go]
                seg[j] = self._face_of_edge(v[j], uu)
                out_vert[j] = uu
                out_face[j], out_bary[j] = self._vertex_point(uu)
                moved[j] = True
        return out_face, out_bary, out_vert, seg, moved

    def _face_step(self, face: np.ndarray, bary: np.ndarray):
        """From points inside or on the edges of faces: to where -grad phi leaves the face;
        across into the neighbour, or along the edge when the field points out of it."""
        mesh = self.mesh
        k = face.size
        db = self.dbary[face]
        scale = np.abs(db).max(axis=1, keepdims=True)
        leaving = db < -1e-12 * scale
        blocked = leaving & (bary <= _EPS_BARY)
        has_block = blocked.any(axis=1)
        out_face, out_bary = face.copy(), bary.copy()
        out_vert = np.full(k, -1, dtype=np.int64)
        seg = face.copy()
        moved = np.zeros(k, dtype=bool)
        dead = np.zeros(k, dtype=bool)

        # 1. free move to the exit edge
        free = ~has_block & leaving.any(axis=1)
        i = np.flatnonzero(free)
        if i.size:
            s_all = np.where(leaving[i], bary[i] / np.where(leaving[i], -db[i], 1.0), np.inf)
            e = np.argmin(s_all, axis=1)
            s = s_all[np.arange(i.size), e]
            b = np.clip(bary[i] + s[:, None] * db[i], 0.0, None)
            b[np.arange(i.size), e] = 0.0
            b /= b.sum(axis=1, keepdims=True)
            nf, nb, nv = self._cross_edge(face[i], b, e)
            out_face[i], out_bary[i], out_vert[i] = nf, nb, nv
            moved[i] = True

        # 2. on an edge with the field pointing out through it
        i = np.flatnonzero(has_block)
        if i.size:
            e = np.argmax(blocked[i], axis=1)
            f = face[i]
            g = mesh.face_neighbors[f, e]
            g_ok = g >= 0
            into = np.zeros(i.size, dtype=bool)
            if g_ok.any():
                gi = np.flatnonzero(g_ok)
                gb = self._map_bary(f[gi], bary[i[gi]], g[gi])
                opp = np.argmin(gb, axis=1)  # corner of g off the shared edge
                into[gi] = self.dbary[g[gi], opp] > 1e-12 * np.abs(self.dbary[g[gi]]).max(1)
                sw = gi[into[gi]]
                out_face[i[sw]] = g[sw]
                out_bary[i[sw]] = gb[into[gi]]
            slide = np.flatnonzero(~into)
            if slide.size:
                ff = f[slide]
                ee = e[slide]
                a = mesh.faces[ff, NEXT[ee]]
                b_ = mesh.faces[ff, PREV[ee]]
                lower = np.where(self.phi[a] <= self.phi[b_], a, b_)
                ii = i[slide]
                out_vert[ii] = lower
                out_face[ii], out_bary[ii] = self._vertex_point(lower)
                seg[ii] = ff
                moved[ii] = True

        # 3. flat face (no descent inside): go to its lowest corner if that is lower
        i = np.flatnonzero(~has_block & ~leaving.any(axis=1))
        if i.size:
            corners = mesh.faces[face[i]]
            low = corners[np.arange(i.size), np.argmin(self.phi[corners], axis=1)]
            here = np.einsum("kj,kj->k", bary[i], self.phi[corners])
            ok = self.phi[low] < here
            out_vert[i[ok]] = low[ok]
            fo, bo = self._vertex_point(low[ok])
            out_face[i[ok]], out_bary[i[ok]] = fo, bo
            moved[i[ok]] = True
            dead[i[~ok]] = True
        return out_face, out_bary, out_vert, seg, moved, dead

    # ---------------------------------------------------------------- helpers
    def _cross_edge(self, face: np.ndarray, bary: np.ndarray, edge: np.ndarray):
        """Points on edge `edge` of `face`: snap to a vertex if at one, else move into
        the neighbouring face (stay put on a boundary edge)."""
        mesh = self.mesh
        k = face.size
        vert = np.full(k, -1, dtype=np.int64)
        at_v = bary.max(axis=1) > 1.0 - _SNAP
        if at_v.any():
            vert[at_v] = mesh.faces[face[at_v], bary[at_v].argmax(axis=1)]
        g = mesh.face_neighbors[face, edge]
        go = ~at_v & (g >= 0)
        out_face, out_bary = face.copy(), bary.copy()
        if go.any():
            out_bary[go] = self._map_bary(face[go], bary[go], g[go])
            out_face[go] = g[go]
        if at_v.any():
            out_face[at_v], out_bary[at_v] = self._vertex_point(vert[at_v])
        return out_face, out_bary, vert

    def _map_bary(self, f: np.ndarray, b: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Barycentric coordinates in faces g of points given in faces f (sharing an edge)."""
        fa, ga = self.mesh.faces[f], self.mesh.faces[g]
        match = (ga[:, :, None] == fa[:, None, :]).astype(np.float64)  # (K, 3g, 3f)
        return np.einsum("kgf,kf->kg", match, b)

    def _vertex_point(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = SurfacePoints.at_vertices(self.mesh, v)
        return p.face, p.bary

    def _face_of_edge(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        e = np.searchsorted(self._edge_keys, lo * self.mesh.n_vertices + hi)
        return self.mesh.edge_faces[e, 0]

    def _end_source(self, face: np.ndarray, vert: np.ndarray) -> np.ndarray:
        """Which source each path finishes at."""
        src = self.finish_source[face]
        v = np.flatnonzero((src < 0) & (vert >= 0))
        if v.size:
            vf = self.mesh.vertex_faces
            pos, owner = _ragged_gather(vf.indptr, vert[v])
            s = self.finish_source[vf.indices[pos]]
            best = best_per_owner(owner, (s >= 0).astype(float), v.size)
            src[v] = np.where(best >= 0, s[np.maximum(best, 0)], -1)
        src[src < 0] = int(np.argmin(self.phi[self.mesh.faces[self.sources.face]].min(1)))
        return np.maximum(src, 0)

    def _finish_face(self, face, vert, end_src):
        """Face holding the final straight segment (one touching the source)."""
        mesh = self.mesh
        out = face.copy()
        v = np.flatnonzero(self.finish_source[face] != end_src)
        if v.size:
            vf = mesh.vertex_faces
            anchor = np.where(vert[v] >= 0, vert[v], mesh.faces[face[v], 0])
            pos, owner = _ragged_gather(vf.indptr, anchor)
            cand = vf.indices[pos]
            score = (self.finish_source[cand] == end_src[v][owner]).astype(float)
            best = best_per_owner(owner, score, v.size)
            out[v] = np.where(best >= 0, cand[np.maximum(best, 0)], self.sources.face[end_src[v]])
        return out

    def _fallback(self, face, bary, vert):
        """Walk the mesh-edge shortest-path tree from each stalled location to a corner of
        a source face. Returns per path (xyz (K, 3), segment faces (K,)) and the source."""
        mesh = self.mesh
        if self._tree is None:
            e = mesh.edges
            w = mesh.edge_lengths
            n = mesh.n_vertices
            g = sp.csr_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                              shape=(n, n))
            corners = mesh.faces[self.sources.face]  # (S, 3)
            _, pred, origin = dijkstra(g, indices=corners.ravel(), return_predecessors=True,
                                       min_only=True)
            owner = np.full(n, -1, dtype=np.int64)
            owner[corners.ravel()] = np.repeat(np.arange(len(self.sources)), 3)
            self._tree = (pred, owner[np.maximum(origin, 0)])
        pred, src_of = self._tree
        cur = np.where(vert >= 0, vert, mesh.faces[face, np.argmax(bary, axis=1)])
        steps = [cur.copy()]
        live = pred[cur] >= 0
        while live.any():  # all stalled paths together, one tree edge per iteration
            cur = np.where(live, pred[np.maximum(cur, 0)], cur)
            steps.append(np.where(live, cur, -1))
            live = live & (pred[cur] >= 0)
        walk = np.stack(steps, axis=1)  # (K, steps), -1 after the end
        out = []
        for row in walk:  # one iteration per stalled path (rare), not per vertex
            wv = row[row >= 0]
            segs = self._face_of_edge(wv[:-1], wv[1:])
            out.append((mesh.vertices[wv], np.r_[self._vertex_point(wv[:1])[0], segs]))
        return out, src_of[walk[:, 0]]

    def _assemble(self, k, rec_pid, rec_xyz, rec_face, fallback, start_face
                  ) -> list[GeodesicPath]:
        pid = np.concatenate(rec_pid)
        xyz = np.concatenate(rec_xyz)
        segf = np.concatenate(rec_face)
        order = np.argsort(pid, kind="stable")
        pid, xyz, segf = pid[order], xyz[order], segf[order]
        bounds = np.searchsorted(pid, np.arange(k + 1))
        paths = []
        for j in range(k):  # one Python iteration per path (tens), not per vertex
            a, b = bounds[j], bounds[j + 1]
            p, fs = xyz[a:b], segf[a + 1:b]
            keep = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 0]
            seg_keep = keep[1:]
            p, fs = p[keep], fs[seg_keep]
            if len(p) == 1:  # started at the source
                p = np.vstack([p, p])
                fs = np.r_[start_face[j]]
            bary = barycentric_coordinates(self.mesh, np.r_[fs[0], fs], p)
            dist = np.einsum("kj,kj->k", bary, self.phi[self.mesh.faces[np.r_[fs[0], fs]]])
            dist[-1] = 0.0
            length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
            paths.append(GeodesicPath(p, dist, fs, length, int(fallback[j])))
        return paths


def straighten_paths(mesh: TriMesh, paths: list[GeodesicPath], phi: np.ndarray,
                     iterations: int = 25, tol: float = 1e-6) -> list[GeodesicPath]:
    """Pull each path taut inside the strip of faces it crosses.

    A descended path crosses a sequence of edges; the shortest polyline through the same
    edges (each crossing free to slide along its edge, vertices on the path held fixed) is a
    convex problem in the crossing parameters t in [0, 1]. It is solved by projected Newton
    steps with one tridiagonal solve for all paths at once (scipy.linalg.solve_banded) and a
    per-path backtracking line search. Descent alone leaves paths up to a few percent too
    long where the field is poor (behind holes, near the boundary); this removes most of it.
    Stops when no path shortens by more than `tol` x its length in an iteration (usually
    10-20 iterations; a few crossings pinned at vertices converge only linearly).
    Segment lengths are smoothed as sqrt(|d|^2 + eps^2), eps = 1e-3 mean edge lengths (with
    1e-4 the crossings that meet at a vertex stall Newton and rotated copies of a mesh end
    0.01 mm apart; with 1e-3 it converges in ~20 steps to 1e-9 mm).
    """
    if not paths:
        return paths
    f = mesh.faces
    sizes = np.array([len(p.xyz) for p in paths])
    xyz = np.concatenate([p.xyz for p in paths])
    pid = np.repeat(np.arange(len(paths)), sizes)
    start = np.cumsum(sizes) - sizes
    # segment faces before/after every point (-1 at path ends)
    seg = np.concatenate([p.faces for p in paths])
    seg_start = np.cumsum(sizes - 1) - (sizes - 1)
    local = np.arange(xyz.shape[0]) - start[pid]
    before = np.full(len(xyz), -1, dtype=np.int64)
    after = np.full(len(xyz), -1, dtype=np.int64)
    inner = (local > 0) & (local < sizes[pid] - 1)
    idx = np.flatnonzero(inner)
    before[idx] = seg[seg_start[pid[idx]] + local[idx] - 1]
    after[idx] = seg[seg_start[pid[idx]] + local[idx]]
    # a point is free to slide when it lies on the edge shared by the faces around it
    free = inner & (before != after)
    fi = np.flatnonzero(free)
    fb, fa = f[before[fi]], f[after[fi]]
    match = fb[:, :, None] == fa[:, None, :]
    shared = match.any(axis=2)
    ok = shared.sum(axis=1) == 2
    a_v = np.where(ok, fb[np.arange(fi.size), np.argmax(shared, axis=1)], 0)
    b_v = np.where(ok, fb[np.arange(fi.size), 2 - np.argmax(shared[:, ::-1], axis=1)], 0)
    a = mesh.vertices[a_v]
    e = mesh.vertices[b_v] - a
    ee = np.einsum("kc,kc->k", e, e)
    t = np.einsum("kc,kc->k", xyz[fi] - a, e) / np.where(ee > 0, ee, 1.0)
    at_vertex = (t <= 1e-7) | (t >= 1 - 1e-7)
    ok &= ~at_vertex & (ee > 0)  # vertices on the path stay where they are
    fi, a, e, t = fi[ok], a[ok], e[ok], t[ok]
    if fi.size == 0:
        return paths

    n = len(xyz)
    var_of = np.full(n, -1, dtype=np.int64)
    var_of[fi] = np.arange(fi.size)
    segv = pid[1:] == pid[:-1]  # segment k joins points k and k+1
    eps2 = (1e-3 * mesh.mean_edge_length) ** 2
    n_paths = len(paths)

    def positions(tv: np.ndarray) -> np.ndarray:
        p = xyz.copy()
        p[fi] = a + tv[:, None] * e
        return p

    def lengths(p: np.ndarray) -> np.ndarray:
        d = p[1:] - p[:-1]
        seg_len = np.sqrt(np.einsum("kc,kc->k", d, d) + eps2) * segv
        return np.bincount(pid[1:], seg_len, n_paths)

    prev_of = np.where(fi > 0, fi - 1, 0)
    next_of = np.where(fi < n - 1, fi + 1, n - 1)
    parity_of = np.arange(fi.size) % 2
    e_len = np.sqrt(ee[ok])
    e_dir = e / e_len[:, None]

    # what the sweeps and Newton steps need that does not change between iterations
    sweeps = []
    for parity in (0, 1):
        sel = np.flatnonzero(parity_of == parity)
        k = fi[sel]
        same_path = (pid[prev_of[sel]] == pid[k]) & (pid[next_of[sel]] == pid[k])
        sweeps.append((sel, a[sel], e_dir[sel], e_len[sel], prev_of[sel], next_of[sel],
                       same_path))
    kp = np.flatnonzero(fi > 0)
    kn = np.flatnonzero(fi < n - 1)
    nxt = np.where(fi < n - 1, var_of[np.minimum(fi + 1, n - 1)], -1)
    c = np.flatnonzero(nxt >= 0)
    # (x, y, x . y, segment) of the Hessian terms: each crossing with the segments before
    # and after it, and with the next crossing through the segment between them
    terms = [(e[kp], e[kp], fi[kp] - 1), (e[kn], e[kn], fi[kn]), (e[c], e[nxt[c]], fi[c])]
    terms = [(x, y, np.einsum("kc,kc->k", x, y), k) for x, y, k in terms]
    regulariser = 1e-12 * ee[ok] / mesh.mean_edge_length
    has_nxt = nxt >= 0
    nxt0 = np.maximum(nxt, 0)

    def sweep(tv: np.ndarray, parity: int) -> np.ndarray:
        """Move every crossing of this parity to the point of its edge that minimises the
        distance to its two neighbours: unfold them onto opposite sides of the edge's line
        (distance to points of a line is unchanged by rotating about it) and cut."""
        sel, aa, dd, ln_e, prv, nx, same_path = sweeps[parity]
        p = positions(tv)
        out = tv.copy()
        s_par = []
        for nb in (prv, nx):
            rel = p[nb] - aa
            along = np.einsum("kc,kc->k", rel, dd)
            off = np.linalg.norm(rel - along[:, None] * dd, axis=1)
            s_par.append((along, off))
        (s1, r1), (s2, r2) = s_par
        den = r1 + r2
        best = np.where(den > 0, s1 + (s2 - s1) * r1 / np.where(den > 0, den, 1.0),
                        0.5 * (s1 + s2))
        out[sel] = np.where(same_path, np.clip(best / ln_e, 0.0, 1.0), tv[sel])
        return out

    pos = positions(t)
    cur = lengths(pos)
    for _ in range(iterations):  # Newton iterations, each over all paths at once
        d = pos[1:] - pos[:-1]
        ln = np.sqrt(np.einsum("kc,kc->k", d, d) + eps2)
        u = d / ln[:, None] * segv[:, None]
        gp = np.zeros_like(pos)
        gp[1:] += u
        gp[:-1] -= u
        g = np.einsum("kc,kc->k", gp[fi], e)

        def quad(x, y, xy, k, d=d, ln=ln):
            """x^T B_k y, B_k = (I - d d^T / l^2) / l the Hessian of segment k's length."""
            dx = np.einsum("kc,kc->k", x, d[k])
            dy = np.einsum("kc,kc->k", y, d[k])
            return (xy - dx * dy / ln[k] ** 2) / ln[k] * segv[k]
        diag = np.zeros(fi.size)
        diag[kp] += quad(*terms[0])
        diag[kn] += quad(*terms[1])
        off = np.zeros(fi.size)
        off[c] = -quad(*terms[2])
        active = ((t <= 1e-6) & (g > 0)) | ((t >= 1 - 1e-6) & (g < 0))  # epsilon-active
        diag = np.where(active, 1.0, diag + regulariser)
        rhs = np.where(active, 0.0, -g)
        off_ok = off * ~active * ~active[nxt0] * has_nxt
        ab = np.zeros((3, fi.size))
        ab[0, 1:] = off_ok[:-1]  # upper diagonal: (k, k+1)
        ab[1] = diag
        ab[2, :-1] = off_ok[:-1]  # lower diagonal: (k+1, k)
        step = solve_banded((1, 1), ab, rhs)
        best_t, best_len = t, cur
        for alpha in (1.0, 0.5, 0.25, 0.125):  # per-path backtracking
            tt = np.clip(t + alpha * step, 0.0, 1.0)
            ll = lengths(positions(tt))
            better = ll < best_len - 1e-13 * np.maximum(best_len, 1.0)
            take = better[pid[fi]]
            best_t = np.where(take, tt, best_t)
            best_len = np.where(better, ll, best_len)
        t = best_t
        # Clipped Newton steps can stall at the bounds; exact one-variable minimisations
        # (odd then even crossings, the others fixed) always descend and unstick them.
        for parity in (0, 1):
            t = sweep(t, parity)
        pos = positions(t)
        new_len = lengths(pos)
        gain = cur - new_len
        cur = new_len
        if gain.max() <= tol * max(float(cur.max()), 1.0):
            break

    # every point's face: the first point lies in its path's first segment face, the others
    # in the face of the segment ending at them; distances and lengths for all paths at once
    pt_face = np.empty(n, dtype=np.int64)
    pt_face[start] = seg[seg_start]
    rest = np.flatnonzero(local > 0)
    pt_face[rest] = seg[seg_start[pid[rest]] + local[rest] - 1]
    bary = barycentric_coordinates(mesh, pt_face, pos)
    dist = np.einsum("kj,kj->k", bary, phi[f[pt_face]])
    dist[start + sizes - 1] = 0.0
    seg_len = np.linalg.norm(pos[1:] - pos[:-1], axis=1) * segv
    length = np.bincount(pid[1:], seg_len, n_paths)
    return [GeodesicPath(pos[a:a + m], dist[a:a + m], p.faces, float(length[j]),
                         p.fallback_edges)
            for j, (p, a, m) in enumerate(zip(paths, start, sizes, strict=True))]


def trace_paths(mesh: TriMesh, field: DistanceField, starts: SurfacePoints) -> list[GeodesicPath]:
    """Geodesic paths from `starts` down `field` to its source; see `PathTracer`."""
    return PathTracer(mesh, field).trace(starts)


def iso_lines(mesh: TriMesh, phi: np.ndarray, level: float) -> list[IsoLine]:
    """The iso-geodesic phi = level (V,) as ordered pieces, longest first."""
    f = mesh.faces
    above = phi[f] >= level  # (F, 3)
    n_above = above.sum(axis=1)
    mixed = np.flatnonzero((n_above == 1) | (n_above == 2))
    if mixed.size == 0:
        return []
    ab = above[mixed]
    # the lonely corner differs from the other two
    lonely = np.where(n_above[mixed] == 1, np.argmax(ab, axis=1), np.argmin(ab, axis=1))
    lonely_below = ~ab[np.arange(mixed.size), lonely]
    e_next = mesh.face_edges[mixed, PREV[lonely]]  # edge (k, k+1), opposite corner k+2
    e_prev = mesh.face_edges[mixed, NEXT[lonely]]  # edge (k+2, k), opposite corner k+1
    src = np.where(lonely_below, e_next, e_prev)
    dst = np.where(lonely_below, e_prev, e_next)

    nodes, inv = np.unique(np.r_[src, dst], return_inverse=True)
    s_id, d_id = inv[: src.size], inv[src.size:]
    succ = np.full(nodes.size, -1, dtype=np.int64)
    succ[s_id] = d_id
    seg_face = np.full(nodes.size, -1, dtype=np.int64)
    seg_face[s_id] = mixed
    seg_face[d_id] = np.where(seg_face[d_id] < 0, mixed, seg_face[d_id])

    e = mesh.edges[nodes]
    pa, pb = phi[e[:, 0]], phi[e[:, 1]]
    den = pb - pa
    t = np.clip(np.divide(level - pa, den, out=np.full_like(pa, 0.5), where=den != 0), 0, 1)
    xyz = (1 - t)[:, None] * mesh.vertices[e[:, 0]] + t[:, None] * mesh.vertices[e[:, 1]]
    fc = f[seg_face]
    bary = (fc == e[:, :1]) * (1 - t)[:, None] + (fc == e[:, 1:]) * t[:, None]

    out = []
    for ch in order_chains(succ):  # one iteration per curve piece
        n = ch.nodes
        out.append(IsoLine(SurfacePoints(seg_face[n], bary[n]), xyz[n], ch.closed))
    out.sort(key=lambda c: -c.length)
    return out

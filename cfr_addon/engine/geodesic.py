"""Geodesic distance by the heat method (Crane, Weischedel and Wardetzky 2013).

    1. heat:     (M + t L) u = delta          t = t_factor * (mean edge length)^2
    2. field:    X = -grad u / |grad u|       per face
    3. Poisson:  L phi = G^T A X              least squares, natural boundary
    4. shift:    phi -= phi(source); clamp at 0; other components get +inf

`HeatGeodesics` factors the matrices once per mesh; each `distance()` is back-substitutions.

Boundary conditions for step 1 on meshes with boundary: "neumann" (natural), "dirichlet"
(u = 0 on the boundary) or "average" of the two, as Crane et al. recommend (section 3.4).

Numerics (see ../docs/geodesics.md for the measurements behind the defaults):
- the source is scaled so the heat values use the whole double range; far from the source
  they fall towards 1e-300 on fine meshes, and each face's three values are rescaled by
  their maximum before the gradient so its direction survives;
- the Poisson matrix is regularised by eps * M (not eps * I, which biases fine meshes);
- cotangents are clamped (operators.MAX_COT) so marching-cubes slivers stay harmless.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .linsolve import SPDFactor
from .mesh import MeshError, SurfacePoints, TriMesh
from .operators import (
    MAX_COT,
    barycentric_gradients,
    cotan_laplacian,
    integrated_divergence,
    mass_matrix,
)

Boundary = Literal["neumann", "dirichlet", "average"]
Sources = int | np.integer | np.ndarray | list | SurfacePoints

#: Default time step factor: t = T_FACTOR * h^2. See docs/geodesics.md for the measurement.
T_FACTOR = 1.0
#: Default boundary condition for the heat step.
BOUNDARY: Boundary = "average"

_HEAT_SCALE = 1e200  # heat at the source ~ 1e200: far-field values stay above 1e-308


@dataclass(frozen=True)
class DistanceField:
    """Geodesic distance (V,) in mm from a source set, with the face gradient used to trace
    paths. `values` is +inf on components that hold no source."""

    values: np.ndarray
    sources: SurfacePoints
    dirichlet_used: bool


class HeatGeodesics:
    """Heat-method geodesic distance on one mesh; factor once, query many sources.

    mesh: the surface (mm). t_factor: heat time step in units of (mean edge length)^2.
    boundary: heat-step boundary condition on meshes with boundary.
    """

    def __init__(self, mesh: TriMesh, t_factor: float = T_FACTOR,
                 boundary: Boundary = BOUNDARY, max_cot: float | None = MAX_COT):
        if boundary not in ("neumann", "dirichlet", "average"):
            raise ValueError(f"boundary must be neumann, dirichlet or average, not {boundary!r}")
        if not t_factor > 0:
            raise ValueError("t_factor must be positive")
        if mesh.n_faces == 0:
            raise MeshError("The mesh has no faces, so there is no surface to measure on.")
        if not np.isfinite(mesh.vertices).all():
            raise MeshError("The mesh has NaN or infinite coordinates; fix them first.")
        self.mesh = mesh
        self.boundary = boundary
        h = mesh.mean_edge_length
        self.t = float(t_factor) * h * h
        self.t_factor = float(t_factor)

        L = cotan_laplacian(mesh, max_cot)
        M = mass_matrix(mesh)
        self._grads = barycentric_gradients(mesh)
        heat = (M + self.t * L).tocsc()
        self._heat = SPDFactor(heat)

        self._interior = None
        self._heat_d = None
        if boundary != "neumann" and mesh.boundary_vertex_mask.any():
            used = np.zeros(mesh.n_vertices, dtype=bool)
            used[mesh.faces.ravel()] = True
            interior = np.flatnonzero(used & ~mesh.boundary_vertex_mask)
            self._interior = interior
            self._heat_d = SPDFactor(heat[interior][:, interior])

        area = max(mesh.total_area, np.finfo(float).tiny)
        self._poisson = SPDFactor((L + (1e-6 / area) * M).tocsc())
        self._component = mesh.vertex_component

    @property
    def backend(self) -> str:
        return self._heat.backend

    # ----------------------------------------------------------------- public
    def distance(self, sources: Sources) -> np.ndarray:
        """(V,) float64 geodesic distance in mm from `sources` (vertex index, indices, or
        SurfacePoints), 0 at the sources, +inf on components without a source."""
        return self.field(sources).values

    def field(self, sources: Sources) -> DistanceField:
        pts = self._as_points(sources)
        delta = np.zeros(self.mesh.n_vertices)
        np.add.at(delta, self.mesh.faces[pts.face].ravel(), pts.bary.ravel())
        scale = _HEAT_SCALE * float(np.mean(self.mesh.vertex_areas[self.mesh.faces[pts.face]]))
        u = self._heat.solve(delta * scale)

        use_d = False
        if self._heat_d is not None:
            on_boundary = self.mesh.boundary_vertex_mask[self.mesh.faces[pts.face]]
            if not np.any(on_boundary & (pts.bary > 0)):
                u_d = np.zeros_like(u)
                u_d[self._interior] = self._heat_d.solve(delta[self._interior] * scale)
                u = u_d if self.boundary == "dirichlet" else 0.5 * (u + u_d)
                use_d = True
            # A source on the boundary carries no heat under u = 0 there: use Neumann.

        x = self._unit_field(u)
        rhs = integrated_divergence(self.mesh, x, self._grads)
        phi = self._poisson.solve(rhs)
        phi = phi - float(np.mean(pts.interpolate(self.mesh, phi)))
        np.maximum(phi, 0.0, out=phi)
        reached = np.isin(self._component, np.unique(self._component[self.mesh.faces[pts.face]]))
        phi[~reached] = np.inf
        return DistanceField(phi, pts, use_d)

    # ---------------------------------------------------------------- helpers
    def _unit_field(self, u: np.ndarray) -> np.ndarray:
        """(F, 3) -grad u / |grad u|, robust to tiny heat values (each face's three values
        are divided by their largest magnitude first; the direction is unchanged)."""
        uf = u[self.mesh.faces]
        m = np.abs(uf).max(axis=1, keepdims=True)
        uf = np.divide(uf, m, out=np.zeros_like(uf), where=m > 0)
        g = np.einsum("fk,fkc->fc", uf, self._grads)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        return -np.divide(g, n, out=np.zeros_like(g), where=n > 0)

    def _as_points(self, sources: Sources) -> SurfacePoints:
        if isinstance(sources, SurfacePoints):
            pts = sources
            if len(pts) == 0:
                raise ValueError("no source points given")
            if pts.face.min() < 0 or pts.face.max() >= self.mesh.n_faces:
                raise ValueError("a source face index is out of range")
            if np.any(pts.bary < -1e-9) or np.any(np.abs(pts.bary.sum(1) - 1) > 1e-6):
                raise ValueError("barycentric coordinates must be >= 0 and sum to 1")
            return pts
        v = np.atleast_1d(np.asarray(sources, dtype=np.int64))
        if v.size == 0:
            raise ValueError("no source vertices given")
        if v.min() < 0 or v.max() >= self.mesh.n_vertices:
            raise ValueError(f"source vertex out of range 0..{self.mesh.n_vertices - 1}")
        return SurfacePoints.at_vertices(self.mesh, v)


def heat_geodesic_distance(mesh: TriMesh, sources: Sources, **kwargs) -> np.ndarray:
    """One-off convenience: factor and solve once. Prefer `HeatGeodesics` for many sources."""
    return HeatGeodesics(mesh, **kwargs).distance(sources)

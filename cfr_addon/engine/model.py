"""The HF-GGR statistical reconstruction model (Jia et al. 2021): skull -> face geodesic grid
(PLSR) -> face (PCA face model fitted to the grid), with uncertainty and partial skulls.

Training, on a cohort in template correspondence (vertex i is the same point on every skull,
and on every face):
1. each face's HF-GGR geodesic grid (network.geodesic_grid from the template's pronasale):
   n_paths x n_steps points, as 3-D coordinates (Y);
2. skull PCA (the skull representation, scores X) and face PCA (the statistical face model);
3. PLSR X -> Y (scikit-learn PLSRegression), the number of components by K-fold
   cross-validation ("determined by cross validity analysis");
4. K-fold cross-validated reconstructions give the per-vertex error spread (mm) that is the
   model's uncertainty, and the grid residual variance that weighs the fit.

Reconstruction (paper eqs. 22-25): start from the mean face; compute the grid on the current
face; solve for the face PCA coefficients that move that grid (its barycentric samples are
linear in the face vertices) onto the predicted grid, regularised by the PCA variances (a
MAP estimate, so the face stays plausible); repeat until the grid stops moving.

Partial skulls: skull PCA scores are estimated from the observed template vertices only (a
Gaussian posterior under the PCA prior); the posterior covariance is carried through the
PLSR and the fit, widening the per-vertex uncertainty where the skull gives no evidence.

Model files are one .npz of arrays plus a JSON `meta` string; nothing is pickled.
"""

from __future__ import annotations

import hashlib
import json
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from sklearn.cross_decomposition import PLSRegression
from sklearn.model_selection import KFold

from .geodesic import HeatGeodesics
from .landmarks import Frame
from .mesh import MeshError, SurfacePoints, TriMesh
from .network import (
    N_PATHS,
    N_STEPS,
    angle_division_targets,
    geodesic_grid,
    sample_paths,
)
from .proximity import LocalClosest
from .registration import Rigid, generalized_procrustes, procrustes
from .tracing import PathTracer

FORMAT = "cfr-hfggr-model"
#: Standard deviation (mm) of a registered skull vertex about the true anatomy, at least:
#: the floor of the noise model when skull scores are estimated from a partial skull.
SKULL_NOISE_MM = 1.0
#: Correlation length (mm) of a skull's departure from the PCA span: sets how many
#: independent observations a partial skull's observed area is worth. Calibrated on the
#: demo cohort (skulls without mandible): with independent vertices the score uncertainty
#: came out ~10x smaller than the actual change of the scores.
SKULL_CORRELATION_MM = 15.0
FORMAT_VERSION = 1
SOFTWARE_VERSION = "0.1.0"


_LOCAL_SEARCH: dict[str, LocalClosest] = {}

#: progress(fraction in [0, 1], what is being done): called between the steps of training;
#: an exception raised from it stops the training (how a user interface cancels it)
Progress = Callable[[float, str], None]
#: shares of the training time (measured on the demo cohort: grids ~65 %, fits and
#: cross-validated reconstructions the rest), for the progress fraction
_GRID_SHARE = 0.65


class ModelError(ValueError):
    """A model file cannot be used. The message says what is wrong and what to do."""


# ============================================================ linear building blocks
@dataclass(frozen=True)
class PCA:
    """mean (D,), components (k, D) orthonormal rows, variances (k,) of the scores."""

    mean: np.ndarray
    components: np.ndarray
    variances: np.ndarray

    @staticmethod
    def fit(x: np.ndarray, explained: float = 0.98, max_modes: int | None = None) -> PCA:
        """PCA of rows x (S, D): the fewest modes explaining `explained` of the variance."""
        mean = x.mean(axis=0)
        xc = x - mean
        # few subjects, many coordinates: eigen-decompose the (S, S) Gram matrix instead of
        # an SVD of (S, D) (same modes, ~30x faster for 120 x 66k)
        gram = xc @ xc.T
        ev, u = np.linalg.eigh(gram)
        ev, u = ev[::-1], u[:, ::-1]
        pos = ev > 1e-12 * max(ev[0], 1e-300) if ev.size else ev > 0
        s = np.sqrt(np.clip(ev[pos], 0.0, None))
        vt = (u[:, pos] / s).T @ xc
        var = s**2 / max(len(x) - 1, 1)
        keep = var > 1e-12 * max(var.max(initial=0.0), 1e-300)
        ratio = np.cumsum(var[keep]) / max(var[keep].sum(), 1e-300)
        k = int(np.searchsorted(ratio, explained) + 1) if keep.any() else 0
        k = min(k, int(keep.sum()))  # explained = 1.0: every mode there is
        if max_modes is not None:
            k = min(k, max_modes)
        comps = vt[:k]
        # a deterministic sign: the largest-magnitude entry of each mode is positive
        sign = np.sign(comps[np.arange(k), np.abs(comps).argmax(axis=1)])
        return PCA(mean, comps * sign[:, None], var[:k])

    @property
    def n_modes(self) -> int:
        return len(self.variances)

    def scores(self, x: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(x) - self.mean) @ self.components.T

    def reconstruct(self, scores: np.ndarray) -> np.ndarray:
        return self.mean + np.atleast_2d(scores) @ self.components


@dataclass(frozen=True)
class LinearMap:
    """y = (x - x_mean) @ coef.T + intercept: a fitted PLSR (or any linear regression)."""

    x_mean: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray

    @staticmethod
    def from_pls(pls: PLSRegression) -> LinearMap:
        return LinearMap(np.asarray(pls._x_mean, dtype=np.float64),
                         np.asarray(pls.coef_, dtype=np.float64),
                         np.asarray(pls.intercept_, dtype=np.float64))

    def predict(self, x: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(x) - self.x_mean) @ self.coef.T + self.intercept


def fit_pls(x: np.ndarray, y: np.ndarray, n_components: int) -> LinearMap:
    """PLSR x -> y with `n_components` latent variables (scikit-learn, unscaled: skull PCA
    scores and grid coordinates are both in millimetres)."""
    k = int(min(n_components, x.shape[1], len(x) - 1))
    pls = PLSRegression(n_components=max(k, 1), scale=False)
    pls.fit(x, y)
    return LinearMap.from_pls(pls)


def choose_pls_components(x: np.ndarray, y: np.ndarray, max_components: int = 15,
                          folds: int = 5, seed: int = 0) -> tuple[int, np.ndarray]:
    """The number of PLSR components with the least K-fold cross-validated squared error
    of y (the paper's "cross validity analysis"); also the error per candidate (mm^2)."""
    kmax = int(max(1, min(max_components, x.shape[1], len(x) - len(x) // folds - 1)))
    err = np.zeros(kmax)
    for train, test in KFold(folds, shuffle=True, random_state=seed).split(x):
        for k in range(1, kmax + 1):  # a handful of candidates
            pred = fit_pls(x[train], y[train], k).predict(x[test])
            err[k - 1] += ((pred - y[test]) ** 2).sum()
    err /= y.size
    return int(np.argmin(err) + 1), err


# ===================================================================== the grid
@dataclass(frozen=True)
class GridSpec:
    """How grids are sampled: paths x steps from the template face's pronasale vertex, in a
    frame (forward, up); targets (n_paths,) boundary vertices and step (mm) fixed for the
    whole model when given (None: the paper's per-face angle division and d_min / steps)."""

    n_paths: int
    n_steps: int
    nose_tip: int
    forward: np.ndarray
    up: np.ndarray
    targets: np.ndarray | None = None
    step: float | None = None

    @property
    def frame(self) -> Frame:
        return Frame(self.forward, self.up)


def face_grid(vertices: np.ndarray, faces: np.ndarray, spec: GridSpec
              ) -> tuple[np.ndarray, sp.csr_matrix]:
    """The HF-GGR grid on one face (template topology): (n_paths * n_steps, 3) points, mm,
    and the (n_paths * n_steps, V) sparse barycentric matrix B with points = B @ vertices."""
    mesh = TriMesh(vertices, faces)
    grid = geodesic_grid(mesh, spec.nose_tip, spec.frame, n_paths=spec.n_paths,
                         n_steps=spec.n_steps, solver=HeatGeodesics(mesh),
                         targets=spec.targets, step=spec.step)
    return grid.xyz.reshape(-1, 3), _bary_matrix(grid.surface, faces, len(vertices))


def _bary_matrix(pts, faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """(K, V) sparse matrix of SurfacePoints' barycentric weights: points = B @ vertices."""
    rows = np.repeat(np.arange(len(pts)), 3)
    return sp.csr_matrix((pts.bary.ravel(), (rows, faces[pts.face].ravel())),
                         shape=(len(pts), n_vertices))


# ==================================================================== the model
@dataclass(frozen=True)
class Reconstruction:
    """A predicted face. vertices (Vf, 3) mm in the template face topology; sd_mm (Vf,) the
    predictive spread per vertex: the root-mean-square 3-D distance (mm) by which held-out
    reconstructions missed that vertex in cross-validation (widened for partial skulls); a
    typical error is smaller than it, as RMS weighs the worst subjects most;
    grid_predicted / grid_fitted (N, 3) mm; coefficients of the face PCA; iterations of the
    fit and the final grid residual (RMS, mm); observed_share of skull vertices that carried
    evidence."""

    vertices: np.ndarray
    sd_mm: np.ndarray
    grid_predicted: np.ndarray
    grid_fitted: np.ndarray
    coefficients: np.ndarray
    iterations: int
    residual_mm: float
    observed_share: float
    seconds: float


@dataclass(frozen=True)
class HFGGRModel:
    """A trained model: arrays only (see the module docstring)."""

    skull_faces: np.ndarray
    face_faces: np.ndarray
    skull_pca: PCA
    face_pca: PCA
    pls: LinearMap
    grid: GridSpec
    grid_noise_var: float  # per coordinate, mm^2 (cross-validated)
    cv_sd_mm: np.ndarray  # (Vf,) cross-validated per-vertex RMS error
    mean_grid: SurfacePoints  # the grid on the mean face (the fit's first step)
    meta: dict = field(default_factory=dict)

    # ------------------------------------------------------------- prediction
    def skull_scores(self, skull: np.ndarray, observed: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Skull PCA scores (k,) of a skull in template correspondence (Vs, 3) mm and their
        posterior covariance (k, k): from the observed vertices only (observed (Vs,) bool,
        default all), under the PCA prior (variances) with the cross-validated residual."""
        x = np.asarray(skull, dtype=np.float64).reshape(-1)
        pca = self.skull_pca
        if observed is None or np.all(observed):
            return pca.scores(x)[0], np.zeros((pca.n_modes, pca.n_modes))
        obs = np.repeat(np.asarray(observed, dtype=bool), 3)
        if obs.sum() < 3 * 10:
            raise MeshError("Too little of the skull was matched to predict a face; check "
                            "the registration report.")
        a = pca.components[:, obs].T  # (D_obs, k)
        r = x[obs] - pca.mean[obs]
        # per-coordinate noise: what the PCA leaves out (out of sample), but never below
        # registration error; residuals are smooth fields, not independent per vertex, so
        # the observed part counts as (observed area) / (pi l^2) independent observations
        noise = max(float(self.meta.get("skull_residual_var", 1.0)), SKULL_NOISE_MM**2)
        mean_skull = TriMesh(pca.mean.reshape(-1, 3), self.skull_faces)
        area = float(mean_skull.vertex_areas[np.asarray(observed, dtype=bool)].sum())
        n_eff = max(area / (np.pi * SKULL_CORRELATION_MM**2), 1.0)
        noise *= max(int(np.sum(observed)) / n_eff, 1.0)
        prec = a.T @ a / noise + np.diag(1.0 / pca.variances)
        cov = np.linalg.inv(prec)
        return cov @ (a.T @ r) / noise, cov

    def predict_grid(self, scores: np.ndarray) -> np.ndarray:
        """(N, 3) predicted grid, mm, from skull scores (k,)."""
        return self.pls.predict(scores)[0].reshape(-1, 3)

    def reconstruct(self, skull: np.ndarray, observed: np.ndarray | None = None, *,
                    update: str = "closest", max_iterations: int | None = None,
                    tol_mm: float = 0.05) -> Reconstruction:
        """Predict the face of a skull (Vs, 3) mm in template correspondence (registration
        brings raw skulls there), in any pose: it is aligned to the model's mean skull by
        rigid Procrustes and the face returned in the skull's own frame. observed (Vs,)
        bool marks the skull vertices that carry evidence (default all).

        The face coefficients are fitted to the predicted grid, starting from the mean
        face's grid positions; then the grid on the current face is found again and the fit
        repeated until it moves less than tol_mm (paper eqs. 24-25). update: how the grid
        is found on the current face: "closest" (the paper's iterative closest points: the
        face points nearest to the predicted grid) or "geodesic" (the HF-GGR grid traced
        again on the current face; slower, one heat factorisation per iteration)."""
        if update not in ("closest", "geodesic"):
            raise ValueError("update must be 'closest' or 'geodesic'")
        max_iterations = (30 if update == "closest" else 4) if max_iterations is None \
            else max_iterations
        t0 = time.perf_counter()
        sk = np.asarray(skull, dtype=np.float64)
        if sk.shape != (len(self.skull_pca.mean) // 3, 3):
            raise ModelError(f"The skull has {sk.shape[0]} vertices but the model's template "
                             f"has {len(self.skull_pca.mean) // 3}; register it first.")
        if not np.isfinite(sk[observed] if observed is not None else sk).all():
            raise MeshError("The skull has NaN or infinite coordinates.")
        # into the model's frame: rigid Procrustes onto the mean skull (observed part)
        w = None if observed is None else np.asarray(observed, dtype=np.float64)
        to_model = procrustes(sk, self.skull_pca.mean.reshape(-1, 3), weights=w)
        back = Rigid(to_model.rotation.T, -to_model.translation @ to_model.rotation)
        sk = to_model.apply(sk)
        scores, cov_s = self.skull_scores(sk, observed)
        target = self.predict_grid(scores)
        fp = self.face_pca
        nv = len(fp.mean) // 3
        comps = fp.components.reshape(fp.n_modes, nv, 3)
        mean = fp.mean.reshape(nv, 3)
        b = _bary_matrix(self.mean_grid, self.face_faces, nv)
        iterations = 0
        face = mean
        if update == "closest":
            near = self._local_closest()  # starts at the mean grid's faces, walks with it
            prev = self.mean_grid.face
        while True:  # fitting iterations
            iterations += 1
            mu, _ = self._fit_coefficients(b, mean, comps, target)
            new_face = mean + np.einsum("k,kvc->vc", mu, comps)
            moved = float(np.abs(new_face - face).max())
            face = new_face
            if iterations >= max_iterations or (iterations > 1 and moved < tol_mm):
                break
            if update == "closest":
                pts, _ = near.query(face, target, prev)
                prev = pts.face
                b = _bary_matrix(pts, self.face_faces, nv)
            else:
                _, b = face_grid(face, self.face_faces, self.grid)
        _, k_mat = self._fit_coefficients(b, mean, comps, target, want_map=True)
        fitted = b @ face
        residual = float(np.sqrt(((fitted - target) ** 2).sum(axis=1).mean()))
        sd = self._predictive_sd(k_mat, comps, cov_s)
        obs_share = 1.0 if observed is None else float(np.mean(observed))
        return Reconstruction(back.apply(face), sd, back.apply(target), back.apply(fitted), mu,
                              iterations, residual, obs_share, time.perf_counter() - t0)

    def _local_closest(self) -> LocalClosest:
        """Local closest-point search on the face template, built once per topology (it
        depends on the faces only: models of one template, e.g. leave-one-out folds, share
        it; building it takes ~0.5 s at 33k faces)."""
        key = _checksum(self.face_faces)
        near = _LOCAL_SEARCH.get(key)
        if near is None:
            near = LocalClosest(self.face_faces, len(self.face_pca.mean) // 3)
            if len(_LOCAL_SEARCH) > 4:
                _LOCAL_SEARCH.clear()
            _LOCAL_SEARCH[key] = near
        return near

    def _fit_coefficients(self, b: sp.csr_matrix, mean: np.ndarray, comps: np.ndarray,
                          target: np.ndarray, want_map: bool = False
                          ) -> tuple[np.ndarray, np.ndarray | None]:
        return fit_face_coefficients(b, mean, comps, self.face_pca.variances,
                                     self.grid_noise_var, target, want_map)

    def _predictive_sd(self, k_mat: np.ndarray, comps: np.ndarray, cov_s: np.ndarray
                       ) -> np.ndarray:
        """Per-vertex SD (Vf,) mm: the cross-validated spread, widened by the skull scores'
        uncertainty (partial skulls) carried through the PLSR and the fit."""
        if not np.any(cov_s):
            return self.cv_sd_mm.copy()
        w = self.pls.coef  # (3N, k_skull): grid = W s + c
        cov_g = w @ cov_s @ w.T
        cov_mu = k_mat @ cov_g @ k_mat.T
        # vertex variance = sum over xyz of P_v cov_mu P_v^T
        extra = np.einsum("kvc,kl,lvc->v", comps, cov_mu, comps)
        return np.sqrt(self.cv_sd_mm**2 + np.maximum(extra, 0.0))

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict[str, np.ndarray]:
        g = self.grid
        return {
            "skull_faces": self.skull_faces, "face_faces": self.face_faces,
            "skull_mean": self.skull_pca.mean, "skull_components": self.skull_pca.components,
            "skull_variances": self.skull_pca.variances,
            "face_mean": self.face_pca.mean, "face_components": self.face_pca.components,
            "face_variances": self.face_pca.variances,
            "pls_x_mean": self.pls.x_mean, "pls_coef": self.pls.coef,
            "pls_intercept": self.pls.intercept,
            "grid_frame": np.stack([g.forward, g.up]), "grid_targets": g.targets,
            "mean_grid_face": self.mean_grid.face, "mean_grid_bary": self.mean_grid.bary,
            "cv_sd_mm": self.cv_sd_mm,
        }

    def save(self, path: str | Path) -> Path:
        """Write the model as .npz (arrays + JSON meta with checksums); returns the path."""
        path = Path(path)
        arrays = self.arrays()
        meta = dict(self.meta)
        meta.update({
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "software_version": SOFTWARE_VERSION, "units": "mm",
            "grid": {"n_paths": self.grid.n_paths, "n_steps": self.grid.n_steps,
                     "nose_tip": self.grid.nose_tip, "step_mm": self.grid.step},
            "grid_noise_var": self.grid_noise_var,
            "template_checksums": template_checksums(self.skull_faces, self.face_faces),
            "array_checksums": {k: _checksum(v) for k, v in arrays.items()},
        })
        with open(path, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), **arrays)
        return path

    @staticmethod
    def load(path: str | Path, expect_template: tuple[np.ndarray, np.ndarray] | None = None
             ) -> HFGGRModel:
        """Read a model file (never unpickling); every problem raises ModelError with what
        to do. expect_template: (skull_faces, face_faces) the caller's topology must match."""
        return load_model(path, expect_template)


def fit_face_coefficients(b: sp.csr_matrix, mean: np.ndarray, comps: np.ndarray,
                          variances: np.ndarray, noise_var: float, target: np.ndarray,
                          want_map: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """MAP face PCA coefficients moving the grid B (mean + sum mu_i P_i) onto `target`
    (N, 3): minimise |A mu - r|^2 / noise_var + sum mu_i^2 / variances_i, A the grid's
    response to each mode, r = target - B mean. b (N, V) sparse; mean (V, 3); comps
    (k, V, 3). Returns mu (k,) and, with want_map, the linear map K (k, 3N), mu = K r."""
    k = comps.shape[0]
    flat = comps.transpose(1, 0, 2).reshape(comps.shape[1], -1)  # (V, k*3)
    a = (b @ flat).reshape(-1, k, 3).transpose(0, 2, 1).reshape(-1, k)  # (3N, k)
    r = (target - b @ mean).ravel()
    s2 = max(noise_var, 1e-12)
    lhs = a.T @ a / s2 + np.diag(1.0 / variances)
    mu = np.linalg.solve(lhs, a.T @ r / s2)
    return mu, (np.linalg.solve(lhs, a.T / s2) if want_map else None)


def _checksum(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode() + str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def template_checksums(skull_faces: np.ndarray, face_faces: np.ndarray) -> dict[str, str]:
    return {"skull": _checksum(np.asarray(skull_faces, dtype=np.int64)),
            "face": _checksum(np.asarray(face_faces, dtype=np.int64))}


_REQUIRED = ("skull_faces", "face_faces", "skull_mean", "skull_components", "skull_variances",
             "face_mean", "face_components", "face_variances", "pls_x_mean", "pls_coef",
             "pls_intercept", "grid_frame", "grid_targets", "mean_grid_face",
             "mean_grid_bary", "cv_sd_mm")


def load_model(path: str | Path, expect_template: tuple[np.ndarray, np.ndarray] | None = None
               ) -> HFGGRModel:
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path} does not exist.")
    if not zipfile.is_zipfile(path):  # np.load would take it for a pickle and refuse that
        raise ModelError(f"{path.name} is not an .npz archive (truncated, or not a model "
                         "file at all): copy it again, or choose the .npz that training wrote.")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ModelError(f"{path.name} is not a readable model file ({exc}); it may be "
                         "truncated: copy it again or retrain.") from None
    except ValueError as exc:  # object arrays refuse to load without pickle
        raise ModelError(f"{path.name} holds non-array data and is refused ({exc}).") from None
    if "meta" not in data:
        raise ModelError(f"{path.name} has no metadata: it is not a CFR model file.")
    try:
        meta = json.loads(str(data.pop("meta")))
    except json.JSONDecodeError:
        raise ModelError(f"{path.name} has damaged metadata; retrain the model.") from None
    if meta.get("format") != FORMAT:
        raise ModelError(f"{path.name} is not a CFR HF-GGR model file.")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelError(f"{path.name} is model format version {meta.get('format_version')}; "
                         f"this software reads version {FORMAT_VERSION}: retrain it here.")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise ModelError(f"{path.name} lacks {', '.join(missing)}; the file is incomplete.")
    sums = meta.get("array_checksums", {})
    bad = [k for k in _REQUIRED if sums.get(k) != _checksum(data[k])]
    if bad:
        raise ModelError(f"{path.name} was modified or damaged ({', '.join(bad)} do not match "
                         "their checksums); use the original file or retrain.")
    if expect_template is not None:
        want = template_checksums(*expect_template)
        if meta.get("template_checksums") != want:
            raise ModelError(f"{path.name} was trained on another template topology than "
                             "this data; register the meshes to the model's template or use "
                             "the matching model.")
    g = meta["grid"]
    grid = GridSpec(int(g["n_paths"]), int(g["n_steps"]), int(g["nose_tip"]),
                    data["grid_frame"][0], data["grid_frame"][1], data["grid_targets"],
                    float(g["step_mm"]))
    return HFGGRModel(
        data["skull_faces"], data["face_faces"],
        PCA(data["skull_mean"], data["skull_components"], data["skull_variances"]),
        PCA(data["face_mean"], data["face_components"], data["face_variances"]),
        LinearMap(data["pls_x_mean"], data["pls_coef"], data["pls_intercept"]),
        grid, float(meta["grid_noise_var"]), data["cv_sd_mm"],
        SurfacePoints(data["mean_grid_face"], data["mean_grid_bary"]), meta)


# ===================================================================== training
@dataclass(frozen=True)
class TrainingData:
    """What training needs from a cohort in correspondence: skulls (S, Vs, 3), faces (S, Vf,
    3) mm, the shared topologies, subject ids and the face template's nose-tip vertex."""

    skulls: np.ndarray
    faces: np.ndarray
    skull_faces: np.ndarray
    face_faces: np.ndarray
    ids: tuple[str, ...]
    nose_tip: int

    @staticmethod
    def from_cohort(cohort) -> TrainingData:
        tip = cohort.face_landmarks.get("pronasale")
        if tip is None:
            raise ValueError("The cohort's face template has no 'pronasale' landmark.")
        return TrainingData(np.asarray(cohort.skulls), np.asarray(cohort.faces),
                            np.asarray(cohort.skull_faces), np.asarray(cohort.face_faces),
                            tuple(cohort.ids), int(tip))


def face_paths(vertices: np.ndarray, faces: np.ndarray, spec: GridSpec
               ) -> tuple[TriMesh, list, float]:
    """Heat distance from the nose tip and the geodesic paths from the spec's targets on one
    face: (mesh, paths, d_min mm). Sampling them is cheap (`network.sample_paths`)."""
    mesh = TriMesh(vertices, faces)
    fld = HeatGeodesics(mesh).field(spec.nose_tip)
    paths = PathTracer(mesh, fld).trace(SurfacePoints.at_vertices(mesh, spec.targets))
    return mesh, paths, float(fld.values[spec.targets].min())


def _paths_only(args: tuple[np.ndarray, np.ndarray, GridSpec]) -> tuple[list, float]:
    """face_paths without the mesh, for worker processes (module level: picklable)."""
    _, paths, d_min = face_paths(*args)
    return paths, d_min


def training_grids(data: TrainingData, spec: GridSpec, jobs: int = 1,
                   progress: Progress | None = None) -> tuple[np.ndarray, GridSpec]:
    """(S, N * 3) grid coordinates of every training face, and the spec with the model's
    fixed targets (angle division on the mean face) and step (the median d_min over the
    training faces / n_steps; on a face with a shorter path the outer points stop at the
    path's start on the rim).

    Why fixed: the paper takes targets and d = d_min / n_steps per face. On the demo cohort
    d_min ranges from 74 to 127 mm, so grid point (i, j) lands at very different anatomy on
    different faces, and only 20 % of the grid's variance was predictable from the skull
    (skull-to-grid cross-validated error 21.8 of 27 mm^2); with fixed targets and step
    51 % (9.8 of 19.2 mm^2). The median rather than the least d_min covers more of the face
    (oracle fit from the true grid: 2.9 mm with the least, 2.5 mm at 1.3 x).

    jobs > 1 traces the faces in that many worker processes (headless training; faces are
    independent, so 2 cores take half the time). progress: see `Progress`, called after
    each face with the share of faces done."""
    nv = data.faces.shape[1]
    mean = TriMesh(data.faces.mean(axis=0).reshape(nv, 3), data.face_faces)
    if spec.targets is None:
        origin = mean.vertices[spec.nose_tip]
        loop = mean.outer_boundary
        if loop.size == 0:
            raise MeshError("The template face has no boundary; the face must be open.")
        tg = angle_division_targets(mean, origin, spec.frame, spec.n_paths, loop)
        spec = replace(spec, targets=tg)
    work = [(f, data.face_faces, spec) for f in data.faces]
    if jobs > 1 and len(work) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=int(jobs)) as pool:
            results = pool.map(_paths_only, work, chunksize=4)
            traced = _reporting(results, len(work), progress)
    else:
        traced = _reporting(map(_paths_only, work), len(work), progress)
    if spec.step is None:
        spec = replace(spec, step=float(np.median([t[1] for t in traced])) / spec.n_steps)
    radii = spec.step * np.arange(1, spec.n_steps + 1)
    grids = np.stack([sample_paths(TriMesh(f, data.face_faces), paths, radii)[0].ravel()
                      for f, (paths, _) in zip(data.faces, traced, strict=True)])
    return grids, spec


def _reporting(results, n: int, progress: Progress | None) -> list:
    """The list of `results` (an iterator of n items), calling progress after each."""
    out = []
    for k, r in enumerate(results, start=1):  # one per subject
        out.append(r)
        if progress is not None:
            progress(k / n, f"geodesic grid of face {k} of {n}")
    return out


def train(data: TrainingData, *, n_paths: int = N_PATHS, n_steps: int = N_STEPS,
          skull_explained: float = 0.99, face_explained: float = 0.98,
          max_pls_components: int = 15, folds: int = 5, seed: int = 0,
          cv_subjects: int = 48, uncertainty: bool = True, jobs: int = 1,
          grids: tuple[np.ndarray, GridSpec] | None = None, frame: Frame | None = None,
          progress: Progress | None = None) -> HFGGRModel:
    """Train the HF-GGR model on a cohort in correspondence (see the module docstring).
    uncertainty=False skips the cross-validated reconstructions behind `cv_sd_mm` (zeros
    then), e.g. inside leave-one-out validation where only the errors are wanted. jobs:
    worker processes for the training grids (see `training_grids`).
    grids: precomputed (grids (S, N * 3), spec) from `training_grids` for these subjects,
    e.g. computed once for all leave-one-out folds. progress: see `Progress`."""
    t0 = time.perf_counter()
    s = len(data.skulls)
    if s < 4:
        raise ValueError(f"Training needs at least 4 subjects, got {s}.")
    frame = Frame.blender_front() if frame is None else frame
    spec = GridSpec(n_paths, n_steps, data.nose_tip, frame.forward, frame.up)
    def report(fraction: float, what: str) -> None:
        if progress is not None:
            progress(min(max(fraction, 0.0), 1.0), what)

    if grids is None:
        y, spec = training_grids(data, spec, jobs=jobs, progress=lambda f, what: report(
            _GRID_SHARE * f, what))
    else:
        y, spec = grids
    report(_GRID_SHARE, "statistical models and the regression")
    t_grid = time.perf_counter() - t0
    # one common frame: each subject's skull (and with it its face and grid) rigidly
    # aligned to the mean skull; new skulls are aligned the same way before prediction
    fits, _ = generalized_procrustes(data.skulls)
    skulls = np.stack([f.apply(x) for f, x in zip(fits, data.skulls, strict=True)])
    faces = np.stack([f.apply(x) for f, x in zip(fits, data.faces, strict=True)])
    y = np.stack([f.apply(g.reshape(-1, 3)).ravel() for f, g in zip(fits, y, strict=True)])
    data = replace(data, skulls=skulls, faces=faces)
    xs = data.skulls.reshape(s, -1)
    xf = data.faces.reshape(s, -1)
    t_align = time.perf_counter() - t0 - t_grid
    skull_pca = PCA.fit(xs, skull_explained)
    face_pca = PCA.fit(xf, face_explained)
    scores = skull_pca.scores(xs)
    n_comp, cv_err = choose_pls_components(scores, y, max_pls_components, folds, seed)
    t_fit = time.perf_counter() - t0 - t_grid - t_align
    pls = fit_pls(scores, y, n_comp)
    skull_res = float(((xs - skull_pca.reconstruct(scores)) ** 2).mean())

    # cross-validated spread of the whole pipeline: held-out subjects (up to cv_subjects,
    # spread over the cohort) reconstructed by their fold's model with the same fit as at
    # prediction time; the per-vertex RMS error is the model's uncertainty
    cv_pick = set(np.linspace(0, s - 1, min(cv_subjects, s)).round().astype(int).tolist())
    nv = data.faces.shape[1]
    sq = np.zeros(nv)
    grid_sq, n_grid = 0.0, 0
    skull_oos_sq, skull_oos_n = 0.0, 0
    n_folds = min(folds, s)
    for fold_no, (train_idx, test_idx) in enumerate(KFold(n_folds, shuffle=True,
                                                          random_state=seed).split(xs)):
        report(_GRID_SHARE + (1 - _GRID_SHARE) * fold_no / n_folds,
               f"cross-validation, fold {fold_no + 1} of {n_folds}")
        sp_ = PCA.fit(xs[train_idx], skull_explained)
        fp_ = PCA.fit(xf[train_idx], face_explained)
        held = xs[test_idx]
        skull_oos_sq += ((held - sp_.reconstruct(sp_.scores(held))) ** 2).sum()
        skull_oos_n += held.size
        pl = fit_pls(sp_.scores(xs[train_idx]), y[train_idx], n_comp)
        pred_grid = pl.predict(sp_.scores(xs[test_idx]))
        grid_sq += ((pred_grid - y[test_idx]) ** 2).sum()
        n_grid += pred_grid.size
        fold = HFGGRModel(data.skull_faces, data.face_faces, sp_, fp_, pl, spec,
                          float(cv_err[n_comp - 1]), np.zeros(nv),
                          _mean_grid(fp_, data.face_faces, spec), {})
        for t in test_idx if uncertainty else ():  # held-out subjects, the full fit
            if t not in cv_pick:
                continue
            face = fold.reconstruct(data.skulls[t]).vertices
            sq += ((face - data.faces[t]) ** 2).sum(axis=1)
    cv_sd = np.sqrt(sq / max(len(cv_pick), 1))
    report(1.0, "done")
    meta = {
        "training_ids": list(data.ids), "n_subjects": s,
        "parameters": {"n_paths": n_paths, "n_steps": n_steps,
                       "skull_explained": skull_explained, "face_explained": face_explained,
                       "pls_components": n_comp, "folds": folds, "seed": seed},
        "pls_cv_error_mm2": cv_err.tolist(),
        # out-of-sample: how far a new skull lies from the PCA span, per coordinate (mm^2)
        "skull_residual_var": max(skull_oos_sq / max(skull_oos_n, 1), skull_res, 1e-6),
        "skull_modes": skull_pca.n_modes, "face_modes": face_pca.n_modes,
        "seconds": {"grids": t_grid, "align": t_align, "fit": t_fit,
                    "cross_validation": time.perf_counter() - t0 - t_grid - t_align - t_fit,
                    "total": time.perf_counter() - t0},
    }
    return HFGGRModel(data.skull_faces, data.face_faces, skull_pca, face_pca, pls, spec,
                      grid_sq / max(n_grid, 1), cv_sd,
                      _mean_grid(face_pca, data.face_faces, spec), meta)


def _mean_grid(face_pca: PCA, faces: np.ndarray, spec: GridSpec) -> SurfacePoints:
    """The grid's surface points on the PCA mean face: where the fit starts."""
    mesh = TriMesh(face_pca.mean.reshape(-1, 3), faces)
    return geodesic_grid(mesh, spec.nose_tip, spec.frame, n_paths=spec.n_paths,
                         n_steps=spec.n_steps, targets=spec.targets, step=spec.step).surface

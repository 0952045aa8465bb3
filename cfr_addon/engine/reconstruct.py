"""From a raw skull mesh (any topology, in the product frame, mm) to a predicted face placed
on that skull: registration of the model's mean skull onto it, the HF-GGR prediction with
the unmatched part of the template treated as missing bone, and the face moved back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import MeshError, TriMesh
from .model import HFGGRModel, Reconstruction
from .registration import (
    NonRigidResult,
    RegistrationQuality,
    Rigid,
    nonrigid_icp,
    procrustes,
    rigid_icp,
)


@dataclass(frozen=True)
class SkullReconstruction:
    """face: the predicted face (template face topology) on the input skull, mm; sd_mm (V,)
    its per-vertex predictive SD; registered_skull: the template skull fitted onto the input
    (V_skull, 3); matched (V_skull,) template skull vertices that found bone; rigid: the
    initial pose, mean skull -> input; quality: the registration report; prediction: the
    model's output."""

    face: TriMesh
    sd_mm: np.ndarray
    registered_skull: np.ndarray
    matched: np.ndarray
    rigid: Rigid
    quality: RegistrationQuality
    prediction: Reconstruction


def initial_alignment(template: TriMesh, target: TriMesh) -> Rigid:
    """A translation matching the lateral centre, the most forward point (-Y) and the top
    (+Z) of the two skulls: robust to a missing mandible, which removes neither."""
    a, b = template.vertices, target.vertices
    t = np.array([b[:, 0].mean() - a[:, 0].mean(), b[:, 1].min() - a[:, 1].min(),
                  b[:, 2].max() - a[:, 2].max()])
    return Rigid(np.eye(3), t)


def reconstruct_skull(model: HFGGRModel, skull: TriMesh, *,
                      landmarks: tuple[np.ndarray, np.ndarray] | None = None,
                      max_unmatched: float = 0.5, refuse_bad: bool = True,
                      prior: str = "skull") -> SkullReconstruction:
    """Predict the face of a raw skull mesh (mm, face toward -Y, +Z up).

    landmarks: optional (template skull vertex indices (L,), points on the input (L, 3))
    for the initial alignment and the registration. max_unmatched: the share of the template
    allowed without bone (a skull without mandible lacks ~12 %). refuse_bad: raise MeshError
    when the registration report fails, instead of predicting from a bad fit. prior: the
    model's fit, "skull" (default) or "face" (the paper's); see `HFGGRModel.reconstruct`.
    """
    if skull.n_faces == 0 or not np.isfinite(skull.vertices).all():
        raise MeshError("The skull mesh is empty or has NaN coordinates.")
    template = TriMesh(model.skull_pca.mean.reshape(-1, 3), model.skull_faces)
    if landmarks is not None:
        idx, pts = landmarks
        init = procrustes(template.vertices[np.asarray(idx)], np.asarray(pts))
    else:
        init = initial_alignment(template, skull)
    rigid, _ = rigid_icp(template, skull, init=init)
    moved = template.with_vertices(rigid.apply(template.vertices))
    lm = None
    if landmarks is not None:
        lm = (np.asarray(landmarks[0]), np.asarray(landmarks[1]))
    reg: NonRigidResult = nonrigid_icp(moved, skull, landmarks=lm, max_unmatched=max_unmatched)
    if refuse_bad and not reg.quality.ok:
        raise MeshError(reg.quality.describe() + "; give landmarks or check the skull's units "
                        "and orientation (face toward -Y, +Z up).")
    # the model aligns the registered skull to its frame and answers in the input's frame
    pred = model.reconstruct(reg.vertices, observed=reg.matched, prior=prior)
    face = TriMesh(pred.vertices, model.face_faces)
    return SkullReconstruction(face, pred.sd_mm, reg.vertices, reg.matched, rigid, reg.quality,
                               pred)

"""Shared helpers for the operator tests (not a test module)."""

from __future__ import annotations

import bpy
import numpy as np

from cfr_addon.blender import convert
from cfr_addon.engine.mesh import TriMesh


def add_face(mesh: TriMesh, name: str = "Face", active: bool = True) -> bpy.types.Object:
    """A mesh object holding `mesh` (mm) in the current scene's units, made active."""
    obj = convert.trimesh_to_object(name, mesh)
    if active:
        make_active(obj)
    return obj


def make_active(obj: bpy.types.Object) -> None:
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)


def float_attr(obj, name: str) -> np.ndarray | None:
    return convert.get_float_attribute(obj.data, name)


def colors(obj, name: str) -> np.ndarray | None:
    return convert.get_color_attribute(obj.data, name)


def undo_round_trip(run, check_absent, check_present) -> None:
    """Push an undo step, run the operator, push again (the bpy module does not push for
    operators called from Python), then undo and redo and check both states."""
    bpy.ops.ed.undo_push(message="before")
    run()
    bpy.ops.ed.undo_push(message="after")
    check_present()
    bpy.ops.ed.undo()
    check_absent()
    bpy.ops.ed.redo()
    check_present()


def bump(mesh: TriMesh, centre_xz: tuple[float, float], sigma: float, mm: float) -> TriMesh:
    """Move vertices along their outward normals by a Gaussian bump of height mm."""
    x, z = mesh.vertices[:, 0], mesh.vertices[:, 2]
    w = mm * np.exp(-((x - centre_xz[0]) ** 2 + (z - centre_xz[1]) ** 2) / sigma ** 2)
    return mesh.with_vertices(mesh.vertices + mesh.vertex_normals * w[:, None])

"""Blender mesh objects <-> engine TriMesh, attributes and color layers.

Geometry leaves Blender in world space and millimetres: the object's world matrix is
applied and Blender units are scaled by the scene's unit scale (1 unit = scale_length
metres = 1000 * scale_length mm). Results come back the same way. Buffers are float32 /
int32 with foreach_get/foreach_set (see the project's Blender notes: 100x faster than
Python loops); nothing here writes to the user's vertices.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..engine.mesh import TriMesh


def mm_per_unit(scene: bpy.types.Scene) -> float:
    """Millimetres per Blender unit for this scene."""
    return 1000.0 * float(scene.unit_settings.scale_length)


def object_to_trimesh(obj: bpy.types.Object, scene: bpy.types.Scene | None = None,
                      evaluated: bool = False) -> TriMesh:
    """The object's mesh as a TriMesh in world space, mm (triangulated by Blender's loop
    triangles). evaluated=True takes the mesh with modifiers applied."""
    if obj is None or obj.type != "MESH":
        raise ValueError("Select a mesh object.")
    scene = bpy.context.scene if scene is None else scene
    if evaluated:
        dg = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(dg)
        me = ev.to_mesh()
        try:
            return _mesh_to_trimesh(me, obj.matrix_world, mm_per_unit(scene))
        finally:
            ev.to_mesh_clear()
    return _mesh_to_trimesh(obj.data, obj.matrix_world, mm_per_unit(scene))


def _mesh_to_trimesh(me: bpy.types.Mesh, matrix_world, scale_mm: float) -> TriMesh:
    n = len(me.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    me.attributes["position"].data.foreach_get("vector", co)
    me.calc_loop_triangles()
    tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    m = np.array(matrix_world, dtype=np.float64)
    v = co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    return TriMesh(v * scale_mm, tri.reshape(-1, 3))


def trimesh_to_object(name: str, mesh: TriMesh, scene: bpy.types.Scene | None = None,
                      collection: bpy.types.Collection | None = None) -> bpy.types.Object:
    """A new object (identity transform) holding `mesh` (mm) in scene units."""
    scene = bpy.context.scene if scene is None else scene
    v = (mesh.vertices / mm_per_unit(scene)).astype(np.float32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.attributes["position"].data.foreach_set("vector", v.ravel())
    f = mesh.faces.astype(np.int32)
    me.loops.add(f.size)
    me.attributes[".corner_vert"].data.foreach_set("value", f.ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    me.update(calc_edges=True)
    obj = bpy.data.objects.new(name, me)
    (collection or scene.collection).objects.link(obj)
    return obj


def polylines_to_object(name: str, lines: list[np.ndarray],
                        scene: bpy.types.Scene | None = None,
                        collection: bpy.types.Collection | None = None) -> bpy.types.Object:
    """A new edge-only object with one chain of edges per polyline ((K, 3) mm each)."""
    scene = bpy.context.scene if scene is None else scene
    pts = np.vstack(lines) / mm_per_unit(scene)
    sizes = np.array([len(p) for p in lines])
    start = np.cumsum(sizes) - sizes
    idx = np.arange(len(pts))
    last = np.repeat(start + sizes - 1, sizes)
    a = idx[idx != last]
    edges = np.stack([a, a + 1], axis=1).astype(np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(pts))
    me.attributes["position"].data.foreach_set("vector", pts.astype(np.float32).ravel())
    me.edges.add(len(edges))
    me.edges.foreach_set("vertices", edges.ravel())
    me.update()
    obj = bpy.data.objects.new(name, me)
    (collection or scene.collection).objects.link(obj)
    return obj


def set_float_attribute(me: bpy.types.Mesh, name: str, values: np.ndarray) -> None:
    """POINT-domain float attribute `name` = values (V,), replacing an existing one."""
    values = np.asarray(values, dtype=np.float32).ravel()
    if values.size != len(me.vertices):
        raise ValueError(f"{name}: {values.size} values for {len(me.vertices)} vertices")
    old = me.attributes.get(name)
    if old is not None and (old.domain != "POINT" or old.data_type != "FLOAT"):
        me.attributes.remove(old)
        old = None
    attr = old or me.attributes.new(name, "FLOAT", "POINT")
    attr.data.foreach_set("value", values)


def get_float_attribute(me: bpy.types.Mesh, name: str) -> np.ndarray | None:
    attr = me.attributes.get(name)
    if attr is None:
        return None
    out = np.empty(len(attr.data), dtype=np.float32)
    attr.data.foreach_get("value", out)
    return out


def set_color_attribute(me: bpy.types.Mesh, name: str, rgba: np.ndarray,
                        make_active: bool = True) -> None:
    """POINT-domain FLOAT_COLOR layer `name` = rgba (V, 4) linear, active and render layer."""
    rgba = np.asarray(rgba, dtype=np.float32).reshape(-1, 4)
    if len(rgba) != len(me.vertices):
        raise ValueError(f"{name}: {len(rgba)} colors for {len(me.vertices)} vertices")
    old = me.color_attributes.get(name)
    if old is not None:
        me.color_attributes.remove(old)
    ca = me.color_attributes.new(name, "FLOAT_COLOR", "POINT")
    ca.data.foreach_set("color", rgba.ravel())
    if make_active:
        me.color_attributes.active_color_name = name
        me.color_attributes.default_color_name = name
    me.update()

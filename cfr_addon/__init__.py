"""Craniofacial reconstruction and evaluation for Blender (extension entry point).

Only register()/unregister() live here; the geometry engine is `cfr_addon.engine` (no bpy)
and the Blender side is `cfr_addon.blender`.
"""


def register() -> None:
    from .blender import register as _register

    _register()


def unregister() -> None:
    from .blender import unregister as _unregister

    _unregister()

"""Everything that imports bpy. register()/unregister() collect the classes of the modules."""

from __future__ import annotations

CLASSES: list[type] = []


def register() -> None:
    import bpy

    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    import bpy

    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

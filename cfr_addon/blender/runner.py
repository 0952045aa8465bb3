"""Running an operator's work in steps: synchronously in execute(), or, in the interactive
UI, one step per timer tick from a modal handler so the status bar shows where it is, the
cursor shows it is busy, and Esc cancels between steps.

An operator using `StepsMixin` defines `steps(context)`, a generator that computes first
and yields a status message before each long step; it writes its results to Blender data
only after the last yield, so a cancelled or failed run leaves nothing half-written. Bad
input is a MeshError/ValueError with one sentence for the user; it becomes an ERROR report.

In background mode (and in the bpy module) `bpy.ops.x('INVOKE_DEFAULT')` runs execute()
and timers never fire, so the modal path is only taken when not bpy.app.background.
"""

from __future__ import annotations

from collections.abc import Iterator

import bpy

from ..engine.mesh import MeshError

USER_ERRORS = (MeshError, ValueError)


def set_status(context: bpy.types.Context, text: str | None) -> None:
    ws = getattr(context, "workspace", None)
    if ws is not None:
        ws.status_text_set(None if text is None else f"CFR: {text}")


class _LiveContext:
    """Stands for `context` inside a modal run: a Context must not be kept between
    handler calls, so every attribute is looked up on the current bpy.context."""

    def __getattr__(self, name: str):
        return getattr(bpy.context, name)


class StepsMixin:
    """Mixin for bpy.types.Operator subclasses (not itself registered: subclassing a
    registered operator breaks Blender's dispatch)."""

    _timer = None
    _gen: Iterator[str] | None = None

    def steps(self, context: bpy.types.Context) -> Iterator[str]:  # pragma: no cover
        raise NotImplementedError
        yield ""

    # -------------------------------------------------------------- synchronous
    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            for message in self.steps(context):
                set_status(context, message)
        except USER_ERRORS as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            set_status(context, None)
        return {"FINISHED"}

    # -------------------------------------------------------------- interactive
    def invoke(self, context: bpy.types.Context, event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        return self.start_modal(context)

    def start_modal(self, context: bpy.types.Context) -> set[str]:
        self._gen = self.steps(_LiveContext())
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.05, window=context.window)
        wm.modal_handler_add(self)
        context.window.cursor_modal_set("WAIT")
        set_status(context, f"{self.bl_label}... (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _finish(self, context: bpy.types.Context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        if self._gen is not None:
            self._gen.close()
            self._gen = None
        if context.window is not None:
            context.window.cursor_modal_restore()
        set_status(context, None)

    def modal(self, context: bpy.types.Context, event) -> set[str]:
        if event.type == "ESC":
            self._finish(context)
            self.report({"WARNING"}, f"{self.bl_label} cancelled; nothing was changed.")
            return {"CANCELLED"}
        if event.type != "TIMER" or event.timer is not self._timer:
            return {"RUNNING_MODAL"}  # the scene must not change under the computation
        try:
            message = next(self._gen)
        except StopIteration:
            self._finish(context)
            return {"FINISHED"}
        except USER_ERRORS as e:
            self._finish(context)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        except Exception:
            self._finish(context)
            raise
        set_status(context, f"{message} (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def cancel(self, context: bpy.types.Context) -> None:
        self._finish(context)

"""The image datablock that receives every render: float, premultiplied, kept with a fake user.

Blender's own 'Render Result' has no readable pixels from Python, so renders also land here. The add-on owns
only a *generated* image of the configured name; an image of that name loaded from a file or linked from a
library is the user's and is never overwritten.
"""

from __future__ import annotations

import threading

import bpy
import numpy as np

from .errors import SceneError

# Renders from a job thread (F12 in the UI) wait here until the main thread may touch bpy.data.
_pending: dict[str, np.ndarray] = {}
_pending_lock = threading.Lock()


def write_image(name: str, pixels: np.ndarray) -> bpy.types.Image:
    """Store ``pixels`` ((height, width, 4) float32, premultiplied, row 0 = top) in the image ``name``."""
    height, width = pixels.shape[:2]
    image = bpy.data.images.get((name, None))
    if image is None:
        image = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
        if image.name != name:  # Blender named it otherwise (an empty or too long name): never found again
            shown = image.name
            bpy.data.images.remove(image)
            quoted = f"'{name}'" if len(name) <= 40 else f"'{name[:40]}...' ({len(name)} characters)"
            raise SceneError(f"Image name {quoted} cannot name a Blender image (Blender would name it "
                             f"'{shown[:40]}'); choose another image name in the Hybrid Shear-Warp render settings")
    elif image.source != "GENERATED":
        own = image.type in ("RENDER_RESULT", "COMPOSITING")
        what = "Blender's own render or viewer image" if own else f"loaded from '{image.filepath}'"
        raise SceneError(f"Image '{name}' is {what} and is not the add-on's to overwrite; choose another image name"
                         " in the Hybrid Shear-Warp render settings")
    if tuple(image.size) != (width, height) or not image.is_float:
        image.generated_width, image.generated_height = width, height
        image.use_generated_float = True
    image.alpha_mode = "PREMUL"
    image.use_fake_user = True
    # Blender images are stored bottom row first.
    image.pixels.foreach_set(np.ascontiguousarray(pixels[::-1]).ravel())
    image.update()
    return image


def write_image_from_any_thread(name: str, pixels: np.ndarray) -> None:
    """Write now on the main thread; from a render job thread, hand over to a main-thread timer."""
    if threading.current_thread() is threading.main_thread():
        write_image(name, pixels)
        return
    with _pending_lock:
        _pending[name] = pixels
    if not bpy.app.timers.is_registered(_write_pending):
        bpy.app.timers.register(_write_pending, first_interval=0.0)


def _write_pending() -> None:
    with _pending_lock:
        items = list(_pending.items())
        _pending.clear()
    for name, pixels in items:
        try:
            write_image(name, pixels)
        except SceneError as exc:
            print(f"Hybrid Shear-Warp: {exc}")


def discard_pending() -> None:
    """Forget writes not yet done (on unregister)."""
    if bpy.app.timers.is_registered(_write_pending):
        bpy.app.timers.unregister(_write_pending)
    with _pending_lock:
        _pending.clear()

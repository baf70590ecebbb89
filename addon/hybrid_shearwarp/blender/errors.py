"""The one exception type whose message is shown to the user as is."""

from __future__ import annotations


class SceneError(Exception):
    """A problem in the user's scene (missing file, wrong grid type, no camera...). The message names the
    object and the problem; the engine and the operators report it with ``report({'ERROR'}, message)``."""

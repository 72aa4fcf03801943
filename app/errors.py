"""User-facing errors.

Every error a user can cause (a bad scene file, a malformed capture, an impossible request) is a
:class:`PnpError` whose message says what is wrong and, where there is one, names the field or the
constraint. The CLI and the server print the message, never a traceback.
"""

from __future__ import annotations

__all__ = ["CaptureError", "InputError", "PerceptionError", "PnpError"]


class PnpError(Exception):
    """Base of every error whose message is meant for the user."""


class InputError(PnpError, ValueError):
    """A user-supplied value is invalid; ``field`` names it (dotted path: ``objects[2].pose``)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


class CaptureError(PnpError):
    """A capture (depth image, camera.json, RealSense recording) cannot be read or is unusable."""


class PerceptionError(PnpError):
    """Perception could not make sense of a capture (no table, nothing at the pick point, ...)."""

"""User-facing errors.

Every error a user can cause (a bad scene file, a malformed capture, an impossible request) is a
:class:`PnpError` whose message says what is wrong and, where there is one, names the field or the
constraint. The CLI and the server print the message, never a traceback.
"""

from __future__ import annotations

__all__ = ["CaptureError", "InputError", "PerceptionError", "PnpError", "check_range"]


class PnpError(Exception):
    """Base of every error whose message is meant for the user."""


class InputError(PnpError, ValueError):
    """A user-supplied value is invalid; ``field`` names it (dotted path: ``objects[2].pose``)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


def check_range(value, lo: float, hi: float, field: str, what: str, unit: str = "rad") -> float:
    """``value`` as a finite float within ``[lo, hi]`` (clipped to it from within 1e-9), or an
    :class:`InputError` naming ``field`` and saying what ``what`` is and may be."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(field, f"expected a number ({unit}), got {value!r}") from None
    if not math.isfinite(v) or v < lo - 1e-9 or v > hi + 1e-9:
        raise InputError(field, f"{what} {v:.3f} {unit} is outside [{lo:.3f}, {hi:.3f}] {unit}")
    return min(max(v, lo), hi)


class CaptureError(PnpError):
    """A capture (depth image, camera.json, RealSense recording) cannot be read or is unusable."""


class PerceptionError(PnpError):
    """Perception could not make sense of a capture (no table, nothing at the pick point, ...)."""

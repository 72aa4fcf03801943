"""The catalogue of shipped scenes: ``<repo>/scenes/``.

Two kinds of entries live there:

* ``<name>.yaml``: a simulated scene file (:mod:`app.scenes.spec`), rendered on demand;
* ``<name>/`` with a ``camera.json``: a recorded capture folder (:mod:`app.scenes.capture_io`).

:func:`resolve_scene` accepts a shipped name or, where paths are allowed, a path to a scene file
or a capture folder. A name that is not shipped and is not an existing path is refused, and a
name with path separators or ``..`` is never looked up inside the catalogue.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from app.errors import InputError
from app.scenes.capture_io import CAMERA_FILE

__all__ = [
    "DEFAULT_SCENE",
    "SCENES_DIR",
    "SceneEntry",
    "list_scenes",
    "resolve_scene",
]

#: The shipped scenes folder of this checkout.
SCENES_DIR: Path = Path(__file__).resolve().parents[2] / "scenes"

#: The scene used when none is named.
DEFAULT_SCENE = "clutter-5-a"

_SCENE_SUFFIXES = (".yaml", ".yml")


@dataclass(frozen=True)
class SceneEntry:
    """A scene the product can load: a ``simulated`` scene file or a ``recorded`` capture folder."""

    name: str
    kind: Literal["simulated", "recorded"]
    path: Path


def _entry_for_path(path: Path) -> SceneEntry | None:
    if path.is_file() and path.suffix.lower() in _SCENE_SUFFIXES:
        return SceneEntry(path.stem, "simulated", path)
    if path.is_dir() and (path / CAMERA_FILE).is_file():
        return SceneEntry(path.name, "recorded", path)
    return None


def list_scenes(root: Path | None = None) -> list[SceneEntry]:
    """The scenes in ``root`` (default :data:`SCENES_DIR`), sorted by name.

    A missing ``root`` lists nothing. Hidden files and folders are skipped.
    """
    root = SCENES_DIR if root is None else Path(root)
    if not root.is_dir():
        return []
    entries = []
    for p in root.iterdir():
        if p.name.startswith("."):
            continue
        e = _entry_for_path(p)
        if e is not None:
            entries.append(e)
    return sorted(entries, key=lambda e: (e.name, e.kind))


def resolve_scene(
    name_or_path: str, root: Path | None = None, *, allow_paths: bool = True
) -> SceneEntry:
    """The scene called ``name_or_path`` in the catalogue, or the scene file/capture at that path.

    Args:
        name_or_path: a shipped scene name (``clutter-5-a``), or (with ``allow_paths``) a path to
            a ``.yaml`` scene file or to a capture folder holding ``camera.json``.
        root: the catalogue folder (default :data:`SCENES_DIR`).
        allow_paths: False to accept shipped names only (for requests from the network).

    Raises:
        InputError: field ``scene``: unknown name (the message lists the available ones), a path
            that does not exist or is neither a scene file nor a capture folder, or (without
            ``allow_paths``) anything that is not a shipped name.
    """
    if not isinstance(name_or_path, str) or not name_or_path.strip():
        raise InputError("scene", "give a scene name or a path to a scene file or capture folder")
    text = name_or_path.strip()
    entries = list_scenes(root)
    by_name = {e.name: e for e in entries}
    available = ", ".join(by_name) or "(none)"
    looks_like_path = "/" in text or "\\" in text or ".." in text
    if not looks_like_path and text in by_name:
        return by_name[text]
    if allow_paths:
        path = Path(text).expanduser()
        if path.exists():
            entry = _entry_for_path(path)
            if entry is None:
                raise InputError(
                    "scene",
                    f"{text!r} is neither a scene file (.yaml) nor a capture folder "
                    f"(a folder with {CAMERA_FILE})",
                )
            return entry
    if looks_like_path:
        what = "no such scene file or capture folder" if allow_paths else "paths are not allowed"
        raise InputError("scene", f"{text!r}: {what}; shipped scenes: {available}")
    raise InputError("scene", f"unknown scene {text!r}; available: {available}")

"""The checkpoints shipped inside the package, and how a file is recorded in metadata and results.

Committed files (shipped checkpoints' metadata, results, reports) must not hold the absolute paths
of the machine that wrote them, so a shipped file is recorded by its package-relative name,
``shipped:agent_objectnav.safetensors``, and any other file as the user gave it (relative paths
stay relative). :func:`resolve_recorded` turns either back into a path.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SHIPPED_PREFIX = "shipped:"


def shipped_dir() -> Path:
    """The folder of the shipped checkpoints (``ask4help/data/checkpoints/``)."""
    return Path(str(resources.files("ask4help") / "data" / "checkpoints"))


def shipped_checkpoint(name: str) -> Path:
    """Path of a checkpoint shipped in the package."""
    return shipped_dir() / name


def record_path(path: str | Path | None) -> str:
    """How ``path`` is written into metadata: ``shipped:NAME`` for a shipped file, else as given."""
    if path is None or str(path) == "":
        return ""
    p = Path(path)
    try:
        if p.resolve().parent == shipped_dir().resolve():
            return SHIPPED_PREFIX + p.name
    except OSError:
        pass
    return str(path)


def resolve_recorded(recorded: str) -> Path:
    """The path a recorded name stands for (``shipped:NAME`` -> the package's file)."""
    if recorded.startswith(SHIPPED_PREFIX):
        return shipped_checkpoint(recorded[len(SHIPPED_PREFIX) :])
    return Path(recorded)


__all__ = ["SHIPPED_PREFIX", "record_path", "resolve_recorded", "shipped_checkpoint", "shipped_dir"]

"""Safe checkpoints: one ``.safetensors`` file, tensors plus JSON metadata, never pickle.

A checkpoint file holds

- tensors: a model ``state_dict`` (and, for trainer state, optimizer tensors under a prefix);
- the safetensors string metadata, with ONE key ``"ask4help"`` whose value is a JSON object::

      {"format_version": 1, "kind": "agent" | "ask4help-policy" | "trainer-state" | ...,
       "task": "...", "observation_spec": {...}, "model_config": {...}, "steps": 123,
       "package_version": "0.1.0", "command": "ask4help train ...", "extra": {...}}

``save_checkpoint`` is atomic: it writes a temporary file in the target directory, fsyncs it and
``os.replace``s it over the target, so a crash leaves either the old or the new file, never half
of one. ``load_checkpoint`` turns every way a file can be wrong into a one-line
:class:`~ask4help.errors.CheckpointError`.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, NotRequired

import torch
from pydantic import Field
from safetensors import safe_open
from safetensors.torch import save as _st_save
from typing_extensions import TypedDict

from ask4help.errors import CheckpointError

FORMAT_VERSION = 1
META_KEY = "ask4help"
_MAX_HEADER = 100 * 1024 * 1024  # safetensors' own limit on the JSON header


class CheckpointMeta(TypedDict):
    """The schema of the ``ask4help`` metadata (checked on every load; unknown keys are kept)."""

    format_version: Annotated[int, Field(ge=1)]
    kind: str
    task: NotRequired[str | None]
    observation_spec: NotRequired[Any]
    model_config: NotRequired[dict[str, Any]]
    steps: NotRequired[Annotated[int, Field(ge=0)] | None]
    package_version: NotRequired[str | None]
    command: NotRequired[str | None]
    extra: NotRequired[dict[str, Any]]


# --------------------------------------------------------------------------- observation specs
def observation_spec(space: Any) -> Any:
    """A JSON description of a gymnasium observation space (used to check a checkpoint fits an env).

    ``Dict`` -> ``{key: spec}``; ``Box`` -> ``{"type": "Box", "shape": [...], "dtype": "uint8"}``;
    ``Discrete`` -> ``{"type": "Discrete", "n": n}``; anything else -> ``{"type": <class name>}``.
    Bounds are left out on purpose: they rarely change what a model can read.
    """
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        return {k: observation_spec(s) for k, s in space.spaces.items()}
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype)}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": [int(n) for n in space.nvec.reshape(-1)], "shape": list(space.shape)}
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "shape": list(space.shape)}
    return {"type": type(space).__name__}


def _normalise(obj: Any) -> Any:
    """JSON round trip, so tuples/lists and int/float keys compare the way they will be stored."""
    return json.loads(json.dumps(obj, sort_keys=True))


def _spec_difference(expected: Any, found: Any, prefix: str = "") -> str:
    """A short description of the first places two specs differ."""
    if isinstance(expected, dict) and isinstance(found, dict):
        parts = []
        for k in sorted(set(expected) | set(found)):
            where = f"{prefix}{k}"
            if k not in found:
                parts.append(f"{where}: missing in checkpoint")
            elif k not in expected:
                parts.append(f"{where}: not expected")
            elif expected[k] != found[k]:
                parts.append(_spec_difference(expected[k], found[k], where + "."))
        return "; ".join(parts[:4]) + ("; ..." if len(parts) > 4 else "")
    return f"{prefix.rstrip('.') or 'spec'}: expected {json.dumps(expected)}, found {json.dumps(found)}"


# --------------------------------------------------------------------------- save
def build_meta(meta: Mapping[str, Any]) -> dict:
    """Fill the defaults of our metadata; keys we do not know are moved under ``extra``."""
    meta = dict(meta)
    if "kind" not in meta:
        raise ValueError("checkpoint metadata needs a 'kind' (e.g. 'agent', 'ask4help-policy')")
    from ask4help._version import __version__

    out: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": meta.pop("kind"),
        "task": meta.pop("task", None),
        "observation_spec": meta.pop("observation_spec", None),
        "model_config": meta.pop("model_config", {}),
        "steps": meta.pop("steps", None),
        "package_version": __version__,
        "command": meta.pop("command", process_command()),
        "extra": dict(meta.pop("extra", {}) or {}),
    }
    meta.pop("format_version", None)
    meta.pop("package_version", None)
    out["extra"].update(meta)
    return _normalise(out)


def process_command() -> str:
    """This process's command line as typed, without the path of the program (a checkpoint must not
    hold this machine's paths): ``ask4help ...`` for the CLI, however started (``python -m ask4help``
    runs ``.../ask4help/__main__.py``), else the program's file name and its arguments."""
    program = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    program = "ask4help" if program in ("ask4help", "__main__.py") else program
    return " ".join([program, *sys.argv[1:]])


def _prepare_tensors(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in state_dict.items():
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"checkpoint entry {k!r} is a {type(v).__name__}, not a tensor")
        # clone: safetensors refuses tensors sharing storage (tied weights, views)
        out[k] = v.detach().to("cpu").contiguous().clone()
    return out


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same dir, fsync, os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def save_checkpoint(path: str | os.PathLike, state_dict: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> dict:
    """Save tensors + our metadata to ``path`` (a ``.safetensors`` file), atomically.

    ``meta`` must contain ``kind``; ``task``, ``observation_spec``, ``model_config``, ``steps``,
    ``command`` (default: this process's command line) and ``extra`` are optional; any other key is
    stored under ``extra``. ``format_version`` and ``package_version`` are filled in.
    Returns the metadata as stored.
    """
    full = build_meta(meta)
    blob = _st_save(_prepare_tensors(state_dict), metadata={META_KEY: json.dumps(full)})
    atomic_write_bytes(path, blob)
    return full


# --------------------------------------------------------------------------- load
def _check_file(path: Path) -> None:
    """Cheap structural checks that give a precise message before safetensors is asked."""
    from ask4help.validation import stat_regular_file

    size = stat_regular_file(path, f"checkpoint {path}", CheckpointError, "a .safetensors file").st_size
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) < 8:
            raise CheckpointError(f"checkpoint {path} is not a safetensors file (only {size} bytes)")
        (n,) = struct.unpack("<Q", head)
        first = f.read(1)
        if n == 0 or n > _MAX_HEADER or first != b"{":
            raise CheckpointError(f"checkpoint {path} is not a safetensors file (bad header)")
        if 8 + n > size:
            raise CheckpointError(f"checkpoint {path} is truncated: header needs {8 + n} bytes, file has {size}")
        raw = first + f.read(n - 1)
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CheckpointError(f"checkpoint {path} is corrupt (unreadable safetensors header)") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"checkpoint {path} is corrupt (safetensors header is not an object)")
    end = 0
    for k, v in header.items():
        if k == "__metadata__":
            continue
        try:
            end = max(end, int(v["data_offsets"][1]))
        except (TypeError, KeyError, IndexError, ValueError):
            raise CheckpointError(f"checkpoint {path} is corrupt (bad entry {k!r} in header)") from None
    if 8 + n + end > size:
        raise CheckpointError(f"checkpoint {path} is truncated: data needs {8 + n + end} bytes, file has {size}")


def read_checkpoint_meta(path: str | os.PathLike, allow_older: bool = False) -> dict:
    """Only the ``ask4help`` metadata of a checkpoint (no tensors are read). Metadata an older
    ask4help wrote (:func:`ask4help.formats.older_parts`) is refused in one line naming
    ``ask4help migrate``, unless ``allow_older`` (the migration itself reads it)."""
    path = Path(path)
    _check_file(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get(META_KEY)
    except Exception as e:  # safetensors raises its own error types
        raise CheckpointError(f"checkpoint {path} is corrupt ({_one_line(e)})") from None
    if raw is None:
        raise CheckpointError(
            f"{path} is a safetensors file but not an ask4help checkpoint (no '{META_KEY}' metadata)"
        )
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError:
        raise CheckpointError(f"checkpoint {path} has corrupt '{META_KEY}' metadata (not JSON)") from None
    if not isinstance(meta, dict) or "kind" not in meta or "format_version" not in meta:
        raise CheckpointError(
            f"checkpoint {path} has incomplete '{META_KEY}' metadata (needs 'kind' and 'format_version')"
        )
    from ask4help.validation import parse

    parse(CheckpointMeta, meta, f"checkpoint {path} metadata", CheckpointError)
    if meta["format_version"] > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format_version {meta['format_version']!r}; "
            f"this ask4help reads up to {FORMAT_VERSION} (upgrade ask4help)"
        )
    if not allow_older:
        from ask4help.formats import older_message, older_parts

        parts = older_parts(meta)
        if parts:
            raise CheckpointError(older_message(f"checkpoint {path}", parts, path))
    return meta


def check_meta(
    meta: Mapping[str, Any],
    path: Any,
    expect_kind: str | None = None,
    expect_task: str | None = None,
    expect_observation_spec: Any = None,
) -> None:
    """Raise a one-line CheckpointError if ``meta`` does not match what the caller expects."""
    if expect_kind is not None and meta.get("kind") != expect_kind:
        raise CheckpointError(f"checkpoint {path} is a {meta.get('kind')!r} checkpoint, expected {expect_kind!r}")
    if expect_task is not None and meta.get("task") != expect_task:
        ref = (meta.get("extra") or {}).get("task_ref") if isinstance(meta.get("extra"), Mapping) else None
        given = f" (--task {ref})" if ref and ref != meta.get("task") else ""
        raise CheckpointError(
            f"checkpoint {path} was made for task {meta.get('task')!r}{given}, expected task {expect_task!r}"
        )
    if expect_observation_spec is not None:
        expected = _normalise(expect_observation_spec)
        found = meta.get("observation_spec")
        if found != expected:
            diff = _spec_difference(expected, found) if found is not None else "checkpoint has none"
            raise CheckpointError(f"checkpoint {path} has a different observation spec: {diff}")


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def load_checkpoint(
    path: str | os.PathLike,
    expect_kind: str | None = None,
    expect_task: str | None = None,
    expect_observation_spec: Any = None,
    device: str | torch.device = "cpu",
) -> tuple[dict[str, torch.Tensor], dict]:
    """Load ``(state_dict, meta)`` from a checkpoint written by :func:`save_checkpoint`.

    Raises :class:`CheckpointError` (one line) for a missing, truncated or corrupt file, a file that
    is not a regular file, not a safetensors checkpoint or lacks our metadata (or whose metadata
    does not fit :class:`CheckpointMeta`, or an older ask4help wrote), a floating-point tensor with NaN or Inf, and a
    kind / task / observation-spec mismatch (the message names what was expected and what was found).
    """
    path = Path(path)
    meta = read_checkpoint_meta(path)
    check_meta(meta, path, expect_kind, expect_task, expect_observation_spec)
    try:
        tensors = {}
        with safe_open(str(path), framework="pt", device=str(device)) as f:
            for k in f.keys():
                tensors[k] = f.get_tensor(k)
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} is corrupt ({_one_line(e)})") from None
    for k, v in tensors.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise CheckpointError(f"checkpoint {path} is corrupt: tensor {k!r} holds NaN or Inf values")
    return tensors, meta


__all__ = [
    "CheckpointMeta",
    "FORMAT_VERSION",
    "META_KEY",
    "atomic_write_bytes",
    "build_meta",
    "check_meta",
    "load_checkpoint",
    "observation_spec",
    "read_checkpoint_meta",
    "save_checkpoint",
]

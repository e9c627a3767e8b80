"""Deployment data as a dataset: every deployed step, one row, in Parquet (``pyarrow``).

Parquet is the columnar format robot-learning datasets are stored in (LeRobot's, Open X-Embodiment's
conversions); a round's file opens with ``pandas.read_parquet`` or ``pyarrow.parquet.read_table``.
One file per round, ``round_NN.parquet``, written atomically (a temporary file in the same folder,
``os.replace``) and never rewritten: writing to a path that exists is refused.

Schema (:data:`COLUMNS`; one row per step, in episode order then step order):

=====================  =========  ====================================================================
column                 type       meaning
=====================  =========  ====================================================================
``round``              int32      the round whose deployment recorded the step
``source``             string     who chose when to ask: ``ask4help``, ``nh`` (Naive Helper), ``expert``
                                  (demonstrations: the expert acted throughout) or ``human`` (a trial)
``split``              string     the split the episode comes from (a training split)
``episode_index``      int32      the episode's place in the round's episode list
``episode_id``         string     the episode's identity (the task's episode id, or the drawn seed)
``step``               int32      0-based step of the episode
``agent_action``       int16      the action the agent proposed (null where it is unknown: a trial's
                                  expert steps)
``expert_action``      int16      the expert's action where the expert acted (null elsewhere)
``action``             int16      the executed action
``actor``              string     who acted: ``agent`` or ``expert``
``asked``              bool       whether the asker asked at this step (differs from ``actor`` where a
                                  budget refused)
``episode_success``    bool       the episode's outcome
``episode_length``     int32      the episode's number of steps
``agent_checksum``     string     SHA-256 of the deployed agent's weights
``policy_checksum``    string     SHA-256 of the asker's weights ("" for Naive Helper and demonstrations)
``calibration_checksum`` string   SHA-256 of the calibration file the operating point came from ("")
``obs.<key>``          binary     the observation the agent read at this step, key ``<key>``: its raw
                                  bytes (C order), dtype and shape in the file's ``ask4help.obs_spec``
=====================  =========  ====================================================================

File metadata: ``ask4help.dataset_version`` (:data:`DATASET_VERSION`), ``ask4help.task``,
``ask4help.obs_spec`` (JSON: key -> dtype and shape of one step's array).
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ask4help.checkpoint import atomic_write_bytes
from ask4help.errors import Ask4HelpError

DATASET_VERSION = 1
ACTORS = ("agent", "expert")
SOURCES = ("ask4help", "nh", "expert", "human")
COLUMNS = (
    "round",
    "source",
    "split",
    "episode_index",
    "episode_id",
    "step",
    "agent_action",
    "expert_action",
    "action",
    "actor",
    "asked",
    "episode_success",
    "episode_length",
    "agent_checksum",
    "policy_checksum",
    "calibration_checksum",
)
OBS_PREFIX = "obs."


def _pa():
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


@dataclass
class RecordedEpisode:
    """One recorded episode: ``obs[key]`` (T, ...), and per step the agent's proposed action (-1:
    unknown), the expert's (-1 where it did not act), the executed one, who acted (True: the expert),
    whether the asker asked; and the episode's outcome."""

    round: int
    source: str
    split: str
    episode_index: int
    episode_id: str
    obs: dict[str, np.ndarray]
    agent_action: np.ndarray
    expert_action: np.ndarray
    action: np.ndarray
    expert_acted: np.ndarray
    asked: np.ndarray
    success: bool

    @property
    def length(self) -> int:
        return int(len(self.action))

    @property
    def labels(self) -> int:
        """Expert labels the episode spent: the steps where the expert acted."""
        return int(self.expert_acted.sum())


@dataclass(frozen=True)
class Provenance:
    """What produced a round's data: the round, who chose when to ask (:data:`SOURCES`), the split,
    and the weights' and calibration's checksums."""

    round: int
    source: str
    split: str
    agent_checksum: str
    policy_checksum: str = ""
    calibration_checksum: str = ""


def episodes_table(episodes: Sequence[RecordedEpisode], task: str, provenance: Provenance):
    """The rows of ``episodes`` as one ``pyarrow.Table`` of the documented schema."""
    pa, _ = _pa()
    if provenance.source not in SOURCES:
        raise Ask4HelpError(f"unknown data source {provenance.source!r}; expected one of: {', '.join(SOURCES)}")
    if not episodes:
        raise Ask4HelpError("no episodes to write")
    keys = sorted(episodes[0].obs)
    spec = {k: {"dtype": str(episodes[0].obs[k].dtype), "shape": list(episodes[0].obs[k].shape[1:])} for k in keys}
    lengths = np.array([e.length for e in episodes], dtype=np.int32)
    n = int(lengths.sum())

    def cat(attr):
        return np.concatenate([getattr(e, attr) for e in episodes])

    def nullable(values):
        values = values.astype(np.int16)
        return pa.array(values, type=pa.int16(), mask=values < 0)

    def const(value, typ):
        return pa.array(np.full(n, value), type=typ) if typ != pa.string() else pa.array([value] * n, type=typ)

    expert = cat("expert_acted").astype(bool)
    columns = {
        "round": const(provenance.round, pa.int32()),
        "source": pa.DictionaryArray.from_arrays(np.zeros(n, dtype=np.int8), pa.array([provenance.source])),
        "split": pa.DictionaryArray.from_arrays(np.zeros(n, dtype=np.int8), pa.array([provenance.split])),
        "episode_index": pa.array(np.repeat([e.episode_index for e in episodes], lengths), type=pa.int32()),
        "episode_id": pa.array(np.repeat(np.array([str(e.episode_id) for e in episodes], dtype=object), lengths)),
        "step": pa.array(np.concatenate([np.arange(m, dtype=np.int32) for m in lengths]), type=pa.int32()),
        "agent_action": nullable(cat("agent_action")),
        "expert_action": nullable(np.where(expert, cat("expert_action"), -1)),
        "action": pa.array(cat("action").astype(np.int16), type=pa.int16()),
        "actor": pa.DictionaryArray.from_arrays(expert.astype(np.int8), pa.array(list(ACTORS))),
        "asked": pa.array(cat("asked").astype(bool)),
        "episode_success": pa.array(np.repeat([bool(e.success) for e in episodes], lengths)),
        "episode_length": pa.array(np.repeat(lengths, lengths), type=pa.int32()),
        "agent_checksum": const(provenance.agent_checksum, pa.string()),
        "policy_checksum": const(provenance.policy_checksum, pa.string()),
        "calibration_checksum": const(provenance.calibration_checksum, pa.string()),
    }
    for k in keys:
        arr = np.ascontiguousarray(np.concatenate([e.obs[k] for e in episodes]))
        width = int(arr[0].nbytes) if n else 0
        blob = pa.py_buffer(arr.tobytes())
        columns[OBS_PREFIX + k] = pa.FixedSizeBinaryArray.from_buffers(pa.binary(width), n, [None, blob])
    meta = {
        b"ask4help.dataset_version": str(DATASET_VERSION).encode(),
        b"ask4help.task": task.encode(),
        b"ask4help.obs_spec": json.dumps(spec, sort_keys=True).encode(),
    }
    return pa.table(columns).replace_schema_metadata(meta)


def write_round(path: str | Path, table) -> Path:
    """Write a round's table to ``path`` atomically; a file already there is never rewritten."""
    _, pq = _pa()
    path = Path(path)
    if path.exists():
        raise Ask4HelpError(f"{path} exists: a round's data is written once and never rewritten")
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(path, sink.getvalue())
    return path


def _spec(schema, path) -> tuple[str, dict]:
    meta = schema.metadata or {}
    try:
        version = int(meta[b"ask4help.dataset_version"])
        spec = json.loads(meta[b"ask4help.obs_spec"])
        task = meta[b"ask4help.task"].decode()
    except (KeyError, ValueError) as e:
        raise Ask4HelpError(f"{path}: not an ask4help deployment dataset (its metadata lacks {e})") from None
    if version != DATASET_VERSION:
        raise Ask4HelpError(f"{path}: dataset version {version}, this ask4help reads version {DATASET_VERSION}")
    missing = [c for c in COLUMNS if c not in schema.names]
    if missing:
        raise Ask4HelpError(f"{path}: the dataset lacks the columns {', '.join(missing)}")
    return task, spec


def _read(path: Path, task: str | None, columns: Sequence[str] | None = None):
    """``(table, obs spec)`` of a round's file, only ``columns`` read where given (Parquet is by column);
    refused in one line: an unreadable or foreign file, one of another version or (``task``) task."""
    _, pq = _pa()
    try:  # pyarrow's ArrowInvalid is a ValueError
        recorded, spec = _spec(pq.read_schema(path), path)
        if task is not None and recorded != task:
            raise Ask4HelpError(f"{path}: recorded for task {recorded!r}, not {task!r}")
        return pq.read_table(path, columns=None if columns is None else list(columns)), spec
    except (OSError, ValueError) as e:
        raise Ask4HelpError(f"{path}: not a readable Parquet file ({' '.join(str(e).split())[:160]})") from None


def _episode_bounds(episode_index: np.ndarray) -> tuple[list[int], list[int]]:
    ends = np.flatnonzero(np.diff(episode_index.astype(np.int64), append=-1) != 0) + 1
    return np.concatenate([[0], ends[:-1]]).astype(np.int64).tolist(), ends.tolist()


def round_outcomes(path: str | Path, task: str | None = None) -> list[tuple[bool, int, int]]:
    """Each episode's ``(success, length, expert labels)`` of a round's file, in order, read from three
    of its columns (no observations: the report and the drift alarm need no more)."""
    table, _ = _read(Path(path), task, ("episode_index", "episode_success", "actor"))
    index = table.column("episode_index").to_numpy()
    success = table.column("episode_success").to_numpy(zero_copy_only=False)
    expert = table.column("actor").to_numpy(zero_copy_only=False) == "expert"
    return [(bool(success[a]), b - a, int(expert[a:b].sum())) for a, b in zip(*_episode_bounds(index), strict=True)]


def read_round(path: str | Path, task: str | None = None) -> list[RecordedEpisode]:
    """The episodes of one round's file, in order (``task``: refuse a file recorded for another task)."""
    path = Path(path)
    table, spec = _read(path, task)
    nullable = ("agent_action", "expert_action")
    cols = {
        c: (table.column(c).fill_null(-1) if c in nullable else table.column(c)).to_numpy(zero_copy_only=False)
        for c in COLUMNS
    }
    obs = {}
    for k, s in spec.items():
        raw = table.column(OBS_PREFIX + k).combine_chunks()
        data = np.frombuffer(raw.buffers()[1], dtype=np.uint8, count=len(raw) * raw.type.byte_width)
        obs[k] = data.view(np.dtype(s["dtype"])).reshape(len(raw), *s["shape"])
    out = []
    expert = cols["actor"] == "expert"
    for a, b in zip(*_episode_bounds(cols["episode_index"]), strict=True):
        out.append(
            RecordedEpisode(
                round=int(cols["round"][a]),
                source=str(cols["source"][a]),
                split=str(cols["split"][a]),
                episode_index=int(cols["episode_index"][a]),
                episode_id=str(cols["episode_id"][a]),
                obs={k: v[a:b].copy() for k, v in obs.items()},
                agent_action=cols["agent_action"][a:b].astype(np.int64),
                expert_action=cols["expert_action"][a:b].astype(np.int64),
                action=cols["action"][a:b].astype(np.int64),
                expert_acted=expert[a:b].copy(),
                asked=cols["asked"][a:b].astype(bool),
                success=bool(cols["episode_success"][a]),
            )
        )
    return out


__all__ = [
    "ACTORS",
    "COLUMNS",
    "DATASET_VERSION",
    "SOURCES",
    "Provenance",
    "RecordedEpisode",
    "episodes_table",
    "read_round",
    "round_outcomes",
    "write_round",
]

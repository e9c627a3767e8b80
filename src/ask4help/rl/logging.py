"""Episode statistics, TensorBoard scalars and a rich progress bar for RL training.

Episode metrics
---------------
At every env step the trainer calls an *episode-metrics hook* ``hook(infos) -> {env_index: {name:
value}}`` that returns, for each env whose episode ended at this step, the scalar results of that
episode. :func:`default_episode_metrics` reads

- ``infos["episode"]`` (gymnasium ``RecordEpisodeStatistics`` style: ``"r"`` -> ``return``,
  ``"l"`` -> ``length``), and
- every scalar under ``infos["episode_metrics"]`` (put there by the env at episode end, e.g.
  ``{"success": 1.0, "spl": 0.7}``); nested dicts are flattened with ``/``, so an env returning
  ``{"expert_proportion": {"config_3": 0.2}}`` logs ``expert_proportion/config_3``,

looking both at the top level and under ``infos["final_info"]`` (SAME_STEP autoreset). The
vector env's per-key masks (``"_success"`` ...) are respected, so a key that only some episodes
report (one reward config, say) only gets values from those episodes. If the hook gives no
``return``/``length`` the trainer fills them from its own counters.

Each name gets its own window of the last ``window`` values (:class:`EpisodeWindow`); the means
are logged to TensorBoard as ``episode/<name>`` and shown in the progress bar. To add metrics the
env cannot compute itself (e.g. a group key from the env index), wrap the default::

    def my_metrics(infos):
        out = default_episode_metrics(infos)
        for i, m in out.items():
            m[f"success/config_{i % 4}"] = m.get("success", 0.0)
        return out

    PPOTrainer(..., hooks=EnvHooks(episode_metrics=my_metrics))
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

EpisodeMetricsHook = Callable[[dict], dict[int, dict[str, float]]]


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (int, float, bool, np.number, np.bool_))


def _flatten_into(out: dict[int, dict[str, float]], block: Mapping, mask: Any, prefix: str) -> None:
    """Add every scalar in a vectorised info ``block`` (arrays + ``_key`` masks) to ``out``."""
    for key, arr in block.items():
        if key.startswith("_"):
            continue
        kmask = block.get("_" + key, mask)
        if isinstance(arr, Mapping):
            _flatten_into(out, arr, kmask, f"{prefix}{key}/")
            continue
        arr = np.asarray(arr)
        if kmask is None or arr.ndim != 1 or arr.dtype == object:
            continue
        for i in np.flatnonzero(np.asarray(kmask)):
            if _is_scalar(arr[i].item()):
                out.setdefault(int(i), {})[prefix + key] = float(arr[i])


def default_episode_metrics(infos: Mapping) -> dict[int, dict[str, float]]:
    """Per finished episode (keyed by env index): ``return``, ``length`` and the env's metrics
    (``info["episode_metrics"]``, or a plain ``info["success"]``)."""
    out: dict[int, dict[str, float]] = {}
    sources = [infos]
    if isinstance(infos.get("final_info"), Mapping):
        sources.append(infos["final_info"])
    for src in sources:
        ep, ep_mask = src.get("episode"), src.get("_episode")
        if isinstance(ep, Mapping) and ep_mask is not None:
            for short, name in (("r", "return"), ("l", "length")):
                if short in ep:
                    _flatten_into(out, {name: ep[short], "_" + name: ep.get("_" + short, ep_mask)}, None, "")
        em = src.get("episode_metrics")
        if isinstance(em, Mapping):
            _flatten_into(out, em, src.get("_episode_metrics"), "")
        elif "success" in src and "_success" in src:  # the task contract's plain info["success"]
            _flatten_into(out, {"success": src["success"], "_success": src["_success"]}, None, "")
    return out


class EpisodeWindow:
    """The last ``size`` values of every episode metric, one deque per name."""

    def __init__(self, size: int = 100):
        self.size = size
        self.values: dict[str, deque] = {}
        self.episodes = 0

    def add(self, metrics: Mapping[str, float]) -> None:
        self.episodes += 1
        for k, v in metrics.items():
            self.values.setdefault(k, deque(maxlen=self.size)).append(float(v))

    def means(self) -> dict[str, float]:
        return {k: float(np.mean(v)) for k, v in self.values.items() if len(v)}

    def state(self) -> dict:
        return {"size": self.size, "episodes": self.episodes, "values": {k: list(v) for k, v in self.values.items()}}

    def load_state(self, state: Mapping) -> None:
        self.size = int(state["size"])
        self.episodes = int(state["episodes"])
        self.values = {k: deque(v, maxlen=self.size) for k, v in state["values"].items()}


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"


class RunLogger:
    """TensorBoard scalars under ``log_dir`` (if given) and a rich progress bar (if ``progress``).

    Only rank 0 should create an enabled logger; ``enabled=False`` makes every call a no-op.
    """

    def __init__(
        self,
        log_dir: Path | None,
        total_steps: int,
        start_step: int = 0,
        progress: bool = True,
        enabled: bool = True,
        description: str = "training",
    ):
        self.enabled = enabled
        self.writer = None
        self._progress = None
        self._task = None
        if not enabled:
            return
        if log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(log_dir))
        if progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
            )
            self._progress.start()
            self._task = self._progress.add_task(description, total=total_steps, completed=start_step, info="")
        self._t0 = time.perf_counter()
        self._step0 = start_step

    def fps(self, step: int) -> float:
        dt = time.perf_counter() - self._t0
        return (step - self._step0) / dt if dt > 0 else 0.0

    def scalars(self, stats: Mapping[str, float], step: int) -> None:
        if self.writer is None:
            return
        for k, v in stats.items():
            self.writer.add_scalar(k, float(v), global_step=step)

    def message(self, text: str) -> None:
        """One line for the console (stderr; above the progress bar while it shows)."""
        if self.enabled:
            print(text, file=sys.stderr, flush=True)

    def progress(self, step: int, stats: Mapping[str, float]) -> None:
        """Advance the bar to ``step``; shows frames/s, return and success (when known)."""
        if self._progress is None:
            return
        shown = [f"fps {self.fps(step):,.0f}"]
        for key, label in (("episode/return", "ret"), ("episode/success", "success")):
            if key in stats:
                shown.append(f"{label} {_fmt(stats[key])}")
        self._progress.update(self._task, completed=step, info=" | ".join(shown))

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
            self.writer = None


__all__ = ["EpisodeMetricsHook", "EpisodeWindow", "RunLogger", "default_episode_metrics"]

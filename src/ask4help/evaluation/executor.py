"""Run independent, seeded jobs one after another or in forked processes; results come back in
the order of the jobs either way, so a parallel run gives the same output as a serial one.

Written here rather than with ``concurrent.futures``: a job's closure (a helper factory over a
loaded policy) is not picklable, and a fork inherits it for free; ``multiprocessing``'s fork
pool does the rest.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

from ask4help.errors import Ask4HelpError
from ask4help.threads import limit_torch_threads

_FORKED: tuple[Callable, Sequence] | None = None  # (fn, jobs), inherited by the forked workers


class SerialExecutor:
    """Every job in this process, in order."""

    def map(self, fn: Callable[[Any], Any], jobs: Sequence) -> Iterator[Any]:
        return (fn(job) for job in jobs)

    def map_unordered(self, fn: Callable[[Any], Any], jobs: Sequence) -> Iterator[tuple[int, Any]]:
        """``(k, fn(jobs[k]))`` as each job is done (here: in order)."""
        return ((k, fn(job)) for k, job in enumerate(jobs))


class ForkedExecutor:
    """Jobs spread over ``workers`` forked processes (one torch thread each), results in order."""

    def __init__(self, workers: int):
        import multiprocessing as mp

        if "fork" not in mp.get_all_start_methods():
            raise Ask4HelpError("--workers > 1 needs the 'fork' start method (Linux, macOS); use --workers 1 here")
        self.workers = workers

    def map(self, fn: Callable[[Any], Any], jobs: Sequence) -> Iterator[Any]:
        if len(jobs) < 2:
            return SerialExecutor().map(fn, jobs)
        return self._pool(fn, jobs, "imap", _run_forked)

    def map_unordered(self, fn: Callable[[Any], Any], jobs: Sequence) -> Iterator[tuple[int, Any]]:
        """``(k, fn(jobs[k]))`` as each job is done, in whatever order the workers finish."""
        if len(jobs) < 2:
            return SerialExecutor().map_unordered(fn, jobs)
        return self._pool(fn, jobs, "imap_unordered", _run_forked_indexed)

    def _pool(self, fn, jobs: Sequence, method: str, run) -> Iterator[Any]:
        """The jobs through a pool of forked workers (they read ``fn`` and ``jobs`` from the fork)."""
        global _FORKED
        import multiprocessing as mp

        _FORKED = (fn, jobs)
        try:
            with mp.get_context("fork").Pool(min(self.workers, len(jobs))) as pool:
                yield from getattr(pool, method)(run, range(len(jobs)))
        finally:
            _FORKED = None


def _run_forked(k: int) -> Any:
    limit_torch_threads(1)
    fn, jobs = _FORKED
    return fn(jobs[k])


def _run_forked_indexed(k: int) -> tuple[int, Any]:
    return k, _run_forked(k)


def warm_engine(task, split: str, engine: str, executor) -> None:
    """Before forking workers for ``split`` on the batched engine (``engine``: ``batched`` or
    ``cached``), what the task's engine looks up, built once over ``executor``'s workers and kept
    here (:attr:`ask4help.tasks.base.EngineSpec.warm`), so that every worker forked after it
    inherits it; nothing for a serial executor (its one process builds what it needs as it goes)."""
    spec = getattr(task, "engine", None)
    if not isinstance(executor, ForkedExecutor) or spec is None or spec.warm is None:
        return
    if engine in ("batched", "cached"):
        spec.warm(split, executor)


def make_executor(workers: int) -> SerialExecutor | ForkedExecutor:
    """Serial for one worker, forked processes for more (``--workers``)."""
    if workers < 1:
        raise Ask4HelpError(f"--workers must be at least 1, got {workers}")
    return SerialExecutor() if workers == 1 else ForkedExecutor(workers)


__all__ = ["ForkedExecutor", "SerialExecutor", "make_executor"]

"""Jobs that run in one forked process at the lowest CPU priority while this process goes on.

``ask4help demo`` writes each task's replays this way: they do not depend on the sweeps, and its
driver leaves a core idle while it loads a task, fits its reduced grid and writes its report, one
task after another; a nice-19 process gets that core and next to nothing while the sweeps' workers
keep both busy. The results are the ones a serial run gives (each job is seeded).

Written here rather than with ``concurrent.futures``: its pool pickles the jobs (a closure over a
loaded task is not picklable; a fork inherits it) and has no way to lower its worker's priority.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from ask4help.errors import Ask4HelpError
from ask4help.threads import limit_torch_threads


class Background:
    """``jobs`` (``(key, fn)`` pairs) run in order in one forked process, nice 19, one torch thread;
    :meth:`result` waits for a key's value. Start it before any thread or Ray connection exists in
    this process (a fork copies only the forking thread)."""

    def __init__(self, jobs: Sequence[tuple[str, Callable[[], Any]]]):
        import multiprocessing as mp

        if "fork" not in mp.get_all_start_methods():
            raise Ask4HelpError("background jobs need the 'fork' start method (Linux, macOS)")
        ctx = mp.get_context("fork")
        self._recv, send = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_serve, args=(list(jobs), send), daemon=True, name="ask4help-background")
        self._proc.start()
        send.close()
        self._done: dict[str, tuple[bool, Any]] = {}

    def result(self, key: str) -> Any:
        """Job ``key``'s value once it is done; its error (one line) if it failed, or if the process
        ended before it."""
        while key not in self._done:
            try:
                k, ok, value = self._recv.recv()
            except EOFError:
                self._proc.join()
                raise Ask4HelpError(
                    f"the background process ended (exit code {self._proc.exitcode}) before job {key!r} was done"
                ) from None
            self._done[k] = (ok, value)
        ok, value = self._done[key]
        if not ok:
            raise value
        return value

    def close(self) -> None:
        """Stop the process if it still runs (an interrupted driver leaves no orphan)."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._recv.close()


def _serve(jobs: list[tuple[str, Callable[[], Any]]], send) -> None:
    """The forked process: each job in order, its value (or its error) sent back; stops at an error."""
    os.nice(19)
    limit_torch_threads(1)
    for key, fn in jobs:
        try:
            send.send((key, True, fn()))
        except Ask4HelpError as e:
            send.send((key, False, Ask4HelpError(str(e))))
            return
        except Exception:  # a bug: its traceback travels, the driver's error names the job
            send.send(
                (key, False, RuntimeError(f"job {key!r} failed in the background process:\n{traceback.format_exc()}"))
            )
            return
    send.close()

"""Jobs as Ray tasks (``--executor ray``): the same results as the local executor, on a Ray cluster.

Ray is an optional extra (``pip install 'ask4help[ray]'``), imported only here and only when asked
for. A job is plain data (:mod:`ask4help.evaluation.jobs`), so it can leave the machine: each is
one Ray task of one CPU, retried by Ray (``max_retries``) when its worker process dies; a job that
raises for a reason of its own stops the run with its one line (the jobs still running are
cancelled). A user's ``module:attribute`` task or agent travels to the workers in the tasks'
runtime environment: the folder its top-level module was imported from is their working
directory (:func:`user_module_env`). Checkpoint paths are absolute, so on a cluster of several
machines they must be on a filesystem every node sees (a node whose copy differs refuses the job:
the sha256 check).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from ask4help.errors import Ask4HelpError

RAY_MISSING = "--executor ray needs Ray: pip install 'ask4help[ray]'"
MAX_RETRIES = 3  # a job whose worker process dies is run again, up to this many times


def import_ray():
    """The ``ray`` module, or the one line that says how to install it."""
    try:
        import ray
    except ImportError:
        raise Ask4HelpError(RAY_MISSING) from None
    return ray


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _installed(path: Path) -> bool:
    import ask4help

    roots = {Path(sys.prefix), Path(sys.base_prefix), Path(ask4help.__file__).resolve().parents[1]}
    return any(path == r or r in path.parents for r in roots)


def module_root(ref: str) -> Path | None:
    """The folder that ``module:attribute``'s top-level module was imported from (the entry of
    ``sys.path`` it needs), or None for a name, a file, or a module installed with Python or
    ask4help (which the workers have)."""
    if ":" not in ref or Path(ref).exists():
        return None
    top = ref.split(":", 1)[0].split(".")[0]
    try:
        module = importlib.import_module(top)
    except ImportError:
        return None
    where = getattr(module, "__file__", None)
    if where is None:
        paths = list(getattr(module, "__path__", []))
        if not paths:
            return None
        root = Path(paths[0]).resolve().parent  # a namespace package
    else:
        where = Path(where).resolve()
        root = where.parent.parent if where.name == "__init__.py" else where.parent
    return None if _installed(root) else root


def user_module_env(refs: Sequence[str]) -> dict | None:
    """The Ray runtime environment that carries the user's modules named by ``refs`` (``--task``,
    ``--agent``): the first one's folder as the working directory (with the files beside the module,
    e.g. an agent's weights), any other folder as a Python module of its own; None when every
    reference is built in or installed."""
    roots: list[Path] = []
    for ref in refs:
        root = module_root(str(ref))
        if root is not None and root not in roots:
            roots.append(root)
    if not roots:
        return None
    env: dict = {"working_dir": str(roots[0])}
    others = []
    for ref in refs:
        root = module_root(str(ref))
        if root is not None and root != roots[0]:
            top = str(ref).split(":", 1)[0].split(".")[0]
            path = root / top if (root / top).is_dir() else root / f"{top}.py"
            if str(path) not in others:
                others.append(str(path))
    if others:
        env["py_modules"] = others
    return env


def _uploaded(runtime_env: dict | None) -> dict | None:
    """``runtime_env`` with its local folders and modules uploaded to the cluster (what ``ray.init``
    does for a job's own runtime environment; a task's must name packages already uploaded), so
    that they travel to every node."""
    if not runtime_env:
        return None
    import tempfile

    from ray._private.runtime_env.py_modules import upload_py_modules_if_needed
    from ray._private.runtime_env.working_dir import upload_working_dir_if_needed

    with tempfile.TemporaryDirectory(prefix="ask4help-ray-") as scratch:
        env = upload_py_modules_if_needed(dict(runtime_env), include_gitignore=True, scratch_dir=scratch)
        env = upload_working_dir_if_needed(env, include_gitignore=True, scratch_dir=scratch)
    env.pop("excludes", None)
    return env


class RayExecutor:
    """Jobs as Ray tasks on the cluster at ``address`` (``auto``: the running one; ``HOST:PORT``;
    None: a local Ray instance started here, or the one this process already connected to).
    ``runtime_env``: what the tasks need beside ask4help (:func:`user_module_env`)."""

    def __init__(self, address: str | None = None, runtime_env: dict | None = None, max_retries: int = MAX_RETRIES):
        ray = import_ray()
        self.runtime_env, self.max_retries, self.started = runtime_env, max_retries, False
        if not ray.is_initialized():
            try:
                if address is None:
                    ray.init(address="local", include_dashboard=False, logging_level="WARNING")
                else:
                    ray.init(address=address, logging_level="WARNING")
            except (ConnectionError, RuntimeError, ValueError) as e:
                where = "start a local Ray instance" if address is None else f"connect to Ray at {address}"
                raise Ask4HelpError(f"--executor ray: cannot {where} ({_first_line(e)})") from None
            self.started = True
        self.runtime_env = _uploaded(runtime_env)

    def close(self) -> None:
        """Shut down the Ray instance this executor started (one it found connected stays)."""
        if self.started:
            import ray

            ray.shutdown()
            self.started = False

    def map_unordered(self, fn: Callable[[Any], Any], jobs: Sequence) -> Iterator[tuple[int, Any]]:
        """``(k, fn(jobs[k]))`` as each Ray task finishes; the tasks left are cancelled when the caller
        stops early (an error, an interrupt)."""
        import ray

        options: dict = {"num_cpus": 1, "max_retries": self.max_retries}
        if self.runtime_env:
            options["runtime_env"] = self.runtime_env
        remote = ray.remote(fn).options(**options)
        refs = [remote.remote(job) for job in jobs]
        index = {ref: k for k, ref in enumerate(refs)}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    yield index[ref], self._get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def map(self, fn: Callable[[Any], Any], jobs: Sequence) -> Iterator[Any]:
        """``fn(job)`` of each job, in the order of ``jobs``."""
        done: dict[int, Any] = {}
        nxt = 0
        for k, result in self.map_unordered(fn, jobs):
            done[k] = result
            while nxt in done:
                yield done.pop(nxt)
                nxt += 1

    def _get(self, ref) -> Any:
        import ray
        from ray import exceptions as rx

        try:
            return ray.get(ref)
        except rx.RayTaskError as e:
            cause = getattr(e, "cause", None)
            if isinstance(cause, Ask4HelpError):
                raise Ask4HelpError(str(cause)) from None
            what = f"{type(cause).__name__}: {_first_line(cause)}" if cause is not None else _first_line(e)
            raise Ask4HelpError(f"a job failed on a Ray worker ({what})") from None
        except rx.RayError as e:
            raise Ask4HelpError(
                f"a job failed on Ray after {self.max_retries} retries ({type(e).__name__}: {_first_line(e)})"
            ) from None


__all__ = ["MAX_RETRIES", "RAY_MISSING", "RayExecutor", "import_ray", "module_root", "user_module_env"]

"""Where commands write: output paths checked BEFORE any work, files written atomically, and run
directories locked so that two runs never share one.

- :func:`check_output_dir` / :func:`check_output_file`: an output that is ``''``, a file where a
  directory is expected (or the reverse), under a file, or not writable is refused with one line
  before a sweep, a calibration or a training run starts, not after its work is done.
- :func:`write_text_atomic` / :func:`write_bytes_atomic`: a temporary file in the same directory,
  fsync, ``os.replace``: a crash or a full disk leaves the old file or the new one, never half.
- :class:`RunDirectory`: a training run's ``--out``. It holds an exclusive ``flock`` on
  ``.ask4help.lock`` for the life of the process (the kernel releases it when the process dies,
  so a killed run never leaves a stale lock), refuses a directory that already holds a run unless
  the run is resumed or ``--overwrite`` is given, and with ``--overwrite`` removes only the
  previous run's own files (config.json, model.safetensors, checkpoints/, tb/).
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
from pathlib import Path

from ask4help.checkpoint import atomic_write_bytes
from ask4help.errors import Ask4HelpError

LOCK_FILE = ".ask4help.lock"
RUN_FILES = ("config.json", "model.safetensors", "checkpoints", "tb")


def _reason(e: OSError) -> str:
    return e.strerror or type(e).__name__


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_dir(d: Path, flag: str, given: Path) -> None:
    try:
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".ask4help-write-test.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise Ask4HelpError(f"{flag} {given}: cannot write into {d} ({_reason(e)})") from None


def check_output_dir(path: Path | str, flag: str = "--out", create: bool = True) -> Path:
    """``path`` as a writable directory (created with ``create``), or a one-line error."""
    if str(path).strip() == "":
        raise Ask4HelpError(f"{flag} is empty; expected a directory path")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise Ask4HelpError(f"{flag} {path} is a file; expected a directory")
    base = _first_existing(path)
    if not base.is_dir():
        raise Ask4HelpError(f"{flag} {path}: {base} is a file, so it cannot hold a directory")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise Ask4HelpError(f"{flag} {path}: cannot create the directory ({_reason(e)})") from None
        _check_writable_dir(path, flag, path)
    else:
        _check_writable_dir(base, flag, path)
    return path


def check_output_file(path: Path | str, flag: str = "--out") -> Path:
    """``path`` as a file that can be written (its directory must exist), or a one-line error."""
    if str(path).strip() == "":
        raise Ask4HelpError(f"{flag} is empty; expected a file path")
    path = Path(path)
    if path.is_dir():
        raise Ask4HelpError(f"{flag} {path} is a directory; expected a file name")
    parent = path.parent
    if not parent.exists():
        raise Ask4HelpError(f"{flag} {path}: directory {parent} does not exist")
    if not parent.is_dir():
        raise Ask4HelpError(f"{flag} {path}: {parent} is a file, so it cannot hold a file")
    _check_writable_dir(parent, flag, path)
    if path.exists() and not os.access(path, os.W_OK):
        raise Ask4HelpError(f"{flag} {path} exists and is not writable")
    return path


write_bytes_atomic = atomic_write_bytes


def write_text_atomic(path: Path | str, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


class RunDirectory:
    """A locked training run directory (see the module docstring). Keep the object alive for the
    whole run; :meth:`release` (or process exit) drops the lock."""

    def __init__(self, path: Path | str, resume: bool = False, overwrite: bool = False, flag: str = "--out"):
        self.path = check_output_dir(path, flag)
        self._fd: int | None = None
        lock = self.path / LOCK_FILE
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise Ask4HelpError(f"{flag} {self.path}: cannot create its lock file ({_reason(e)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = ""
            try:
                holder = os.pread(fd, 32, 0).decode().strip()
            except OSError:
                pass
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                who = f" (pid {holder})" if holder.isdigit() else ""
                raise Ask4HelpError(
                    f"{flag} {self.path} is in use by another ask4help run{who}; "
                    "wait for it to end or choose another directory"
                ) from None
            raise Ask4HelpError(f"{flag} {self.path}: cannot lock it ({_reason(e)})") from None
        self._fd = fd
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        others = sorted(p.name for p in self.path.iterdir() if p.name != LOCK_FILE)
        if resume:
            return
        if others and not overwrite:
            self.release()
            shown = ", ".join(others[:4]) + (", ..." if len(others) > 4 else "")
            hint = f"continue the run with --resume {self.path}, " if "config.json" in others else ""
            raise Ask4HelpError(
                f"{flag} {self.path} is not empty ({shown}): {hint}pass --overwrite to replace "
                "the run there, or choose an empty directory"
            )
        if overwrite:
            for name in RUN_FILES:
                p = self.path / name
                try:
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    elif p.exists() or p.is_symlink():
                        p.unlink()
                except OSError as e:
                    self.release()
                    raise Ask4HelpError(f"--overwrite: cannot remove {p} ({_reason(e)})") from None

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> RunDirectory:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


__all__ = [
    "LOCK_FILE",
    "RunDirectory",
    "check_output_dir",
    "check_output_file",
    "write_bytes_atomic",
    "write_text_atomic",
]

"""The one registry of tasks: the built-in ones by name, a user's by ``module:attribute`` or by
:func:`register_task`. A name is resolved here, once, at the edge (the CLI, or reading a stored run)."""

from __future__ import annotations

from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.refs import import_ref
from ask4help.tasks.base import Task

_BUILTIN = {
    "objectnav": "ask4help.tasks.objectnav:OBJECTNAV",
    "objectnav-tiny": "ask4help.tasks.objectnav:OBJECTNAV_TINY",
    "rearrangement": "ask4help.tasks.rearrangement:REARRANGEMENT",
    "rearrangement-tiny": "ask4help.tasks.rearrangement:REARRANGEMENT_TINY",
    "objectnav3d": "ask4help.tasks.objectnav3d:OBJECTNAV3D",
    "objectnav3d-tiny": "ask4help.tasks.objectnav3d:OBJECTNAV3D_TINY",
}
_REGISTRY: dict[str, Task] = {}
_BY_REF: dict[str, Task] = {}


def register_task(task: Task) -> Task:
    """Make ``task`` available by its name in this process (a name may be registered once)."""
    if not isinstance(task, Task):
        raise Ask4HelpError(f"register_task needs an ask4help.Task, got {type(task).__name__}")
    known = _REGISTRY.get(task.name)
    if known is not None and known is not task:
        raise Ask4HelpError(f"another task is already registered as {task.name!r}")
    _REGISTRY[task.name] = task
    return task


def task_names() -> list[str]:
    return sorted(set(_BUILTIN) | set(_REGISTRY))


def builtin_task_names() -> list[str]:
    """The tasks shipped with the package, in the order they were added."""
    return list(_BUILTIN)


def get_task(ref: str | Task) -> Task:
    """A task by registered name, as ``module:attribute``, or the Task itself."""
    if isinstance(ref, Task):
        return register_task(ref)
    if not isinstance(ref, str):
        raise Ask4HelpError(f"a task is a name or module:attribute, got {type(ref).__name__}")
    if ref in _REGISTRY:
        return _REGISTRY[ref]
    if ref in _BUILTIN:
        return register_task(_load(_BUILTIN[ref], "task"))
    if ":" in ref:
        if ref not in _BY_REF:  # imported once per process
            _BY_REF[ref] = register_task(_load(ref, "--task"))
        return _BY_REF[ref]
    # the built-in tasks first: a process that registered many tasks of its own still shows them
    registered = sorted(set(_REGISTRY) - set(_BUILTIN))
    raise UnknownChoiceError("task", ref, [*builtin_task_names(), "module:attribute", *registered])


def _load(ref: str, what: str) -> Task:
    obj = import_ref(ref, what)
    if not isinstance(obj, Task) and callable(obj):
        obj = obj()
    if not isinstance(obj, Task):
        raise Ask4HelpError(
            f"{what} {ref!r} is a {type(obj).__name__}, not an ask4help.Task (or a function returning one)"
        )
    return obj


__all__ = ["builtin_task_names", "get_task", "register_task", "task_names"]

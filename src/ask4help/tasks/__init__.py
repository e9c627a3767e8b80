"""Tasks: the :class:`Task` type, the one registry, and the built-in tasks.

Every command takes a task by registered name (``objectnav``, ``objectnav-tiny``, ...) or as
``module:attribute`` naming a :class:`Task` (or a function without arguments that returns one) in a
module importable from the current directory or ``PYTHONPATH``. The name is resolved once, at the
edge (the CLI, or reading a stored run); below it a :class:`Task` value is passed. Nothing above
this layer (``help/``, ``evaluation/``) knows which task it runs.

* ``base.py``: :class:`Task`, a small core (the user's contract) plus optional groups
  (:class:`AgentSpec`, :class:`EngineSpec`, :class:`ReportSpec`);
* ``contract.py``: what a task's env must report, and the per-episode metrics read from it;
* ``check.py``: :func:`check_task`, one episode run against the contract;
* ``registry.py``: :func:`get_task` / :func:`register_task`;
* ``objectnav.py``, ``rearrangement.py``, ``objectnav3d.py``: the built-in tasks, each assembled
  in one file from its world (``envs/``), expert (``experts/``) and agent (``agents/``) with
  ``kit.py``.
"""

from ask4help.refs import import_ref
from ask4help.tasks.base import DRAWN_DEFAULT, AgentSpec, EngineSpec, ReportSpec, Task
from ask4help.tasks.check import TaskContractError, check_task
from ask4help.tasks.contract import episode_metrics, spl
from ask4help.tasks.registry import builtin_task_names, get_task, register_task, task_names

__all__ = [
    "DRAWN_DEFAULT",
    "AgentSpec",
    "EngineSpec",
    "ReportSpec",
    "Task",
    "TaskContractError",
    "builtin_task_names",
    "check_task",
    "episode_metrics",
    "get_task",
    "import_ref",
    "register_task",
    "spl",
    "task_names",
]

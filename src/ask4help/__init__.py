"""ask4help: learn when a frozen embodied agent should ask an expert for help.

Layout (one job per sub-package):

- ``ask4help.Task``        one object that says everything a task is (``ask4help.tasks``)
- ``ask4help.envs``        embodied tasks (MiniGrid ObjectNav) and their scenes/episodes
- ``ask4help.experts``     experts that give the action for an env's current state
- ``ask4help.agents``      frozen recurrent agents (interface + the built-in one)
- ``ask4help.rl``          recurrent PPO, written once, used for agents and Ask4Help
- ``ask4help.help``        the help loop, the Ask4Help policy, its rewards and training
- ``ask4help.evaluation``  metrics, evaluation runs, sweeps and reports
- ``ask4help.cli``         the ``ask4help`` command line
"""

__version__ = "0.1.0"

from ask4help.tasks import Task, get_task, register_task  # noqa: E402

__all__ = ["Task", "__version__", "get_task", "register_task"]

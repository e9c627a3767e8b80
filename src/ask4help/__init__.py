"""ask4help: learn when a frozen embodied agent should ask an expert for help.

Layout (one job per sub-package; imports run down this list, never up):

- ``ask4help.config``      typed, frozen configs and their defaults (and ``runs``: what a run is)
- ``ask4help.rl``          recurrent PPO / DD-PPO, written once, used for agents and Ask4Help
- ``ask4help.envs``        the worlds (MiniGrid ObjectNav and rearrangement, MiniWorld 3D ObjectNav)
- ``ask4help.agents``      frozen recurrent agents (interface, the built-in ones, their training)
- ``ask4help.experts``     experts that give the action for an env's current state
- ``ask4help.tasks``       ``Task`` (a world + its expert + its agent), the registry, ``check_task``
- ``ask4help.help``        the help loop, the Ask4Help policy, its rewards and training
- ``ask4help.evaluation``  helpers, metrics, evaluation runs, calibration, sweeps and reports
- ``ask4help.human``       a person as the expert (the web page, its trials and report)
- ``ask4help.cli``         the ``ask4help`` command line (commands only)
"""

from ask4help._version import __version__
from ask4help.tasks import AgentSpec, EngineSpec, ReportSpec, Task, check_task, get_task, register_task

__all__ = ["AgentSpec", "EngineSpec", "ReportSpec", "Task", "__version__", "check_task", "get_task", "register_task"]

"""Typed configs for the whole project, with every default in this package (one module per layer
of the project: the value types, the worlds, learning, evaluation); ``ask4help.config`` exports
them all.

Each run writes the config it used (``dataclasses.asdict``) next to its checkpoint, and every
checkpoint carries it, so a run can be rebuilt from its files alone.
"""

from __future__ import annotations

from ask4help.config.base import (  # noqa: F401
    Finite,
    Fraction,
    NonNegFloat,
    NonNegInt,
    PosFloat,
    PosInt,
    Seed,
    config_hash,
    from_dict,
    to_dict,
)
from ask4help.config.evaluation import (  # noqa: F401
    DEMO_SWEEP,
    CalibrationPlan,
    GridProbe,
    SweepConfig,
    TrainingEvalConfig,
)
from ask4help.config.improve import FinetuneConfig, ImproveConfig  # noqa: F401
from ask4help.config.learning import (  # noqa: F401
    AGENT_PPO,
    ENGINES,
    HELP_PPO,
    OBJECTNAV3D_DAGGER,
    AgentConfig,
    AskRewardConfig,
    DAggerConfig,
    HelpLoopConfig,
    HelpPolicyConfig,
    HelpSetup,
    PPOConfig,
    SuccessPredictorConfig,
    graded_fail_costs,
)
from ask4help.config.worlds import (  # noqa: F401
    House3DConfig,
    Nav3DConfig,
    NavRewardConfig,
    ObjectNav3DConfig,
    ObjectNavConfig,
    RearrangementConfig,
    RearrangementSplitConfig,
    RoomConfig,
    SceneConfig,
    SplitConfig,
)

__all__ = [
    "AGENT_PPO",
    "AgentConfig",
    "AskRewardConfig",
    "CalibrationPlan",
    "DAggerConfig",
    "DEMO_SWEEP",
    "ENGINES",
    "Finite",
    "FinetuneConfig",
    "Fraction",
    "GridProbe",
    "HELP_PPO",
    "HelpLoopConfig",
    "HelpPolicyConfig",
    "HelpSetup",
    "House3DConfig",
    "ImproveConfig",
    "Nav3DConfig",
    "NavRewardConfig",
    "NonNegFloat",
    "NonNegInt",
    "OBJECTNAV3D_DAGGER",
    "ObjectNav3DConfig",
    "ObjectNavConfig",
    "PPOConfig",
    "PosFloat",
    "PosInt",
    "RearrangementConfig",
    "RearrangementSplitConfig",
    "RoomConfig",
    "SceneConfig",
    "Seed",
    "SplitConfig",
    "SuccessPredictorConfig",
    "SweepConfig",
    "TrainingEvalConfig",
    "config_hash",
    "from_dict",
    "graded_fail_costs",
    "to_dict",
]

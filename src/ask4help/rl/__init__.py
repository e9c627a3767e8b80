"""Recurrent PPO, written once and used for embodied agents and Ask4Help policies.

- :mod:`ask4help.rl.ppo`            ``PPOTrainer`` (the loop), the ``RecurrentActorCritic`` interface
- :mod:`ask4help.rl.ppo_loss`       the update's math: the clipped loss of a minibatch, the chunks' states
- :mod:`ask4help.rl.torch_helpers`  seeding, Adam, observations as tensors
- :mod:`ask4help.rl.autoreset`      one step shape for gymnasium's NEXT_STEP and SAME_STEP autoreset
- :mod:`ask4help.rl.collective`     ``Local`` / ``TorchDistributed``: what the loop asks of other ranks
- :mod:`ask4help.rl.state`          ``TrainerState``: the trainer's state as one value (its ``RolloutState``, ...)
- :mod:`ask4help.rl.callbacks`      the loop's side concerns (logging, checkpoints) as SB3-shaped callbacks
- :mod:`ask4help.rl.trainer_state`  checkpoints and exact resume
- :mod:`ask4help.rl.run_dir`        the run directory's files: config.json, finding the checkpoints
- :mod:`ask4help.rl.overlap`        overlapped rollouts: the next rollout collected in a forked process
- :mod:`ask4help.rl.distributed`    joining a torchrun process group (DD-PPO)
- :mod:`ask4help.rl.buffer`         rollout storage and GAE
- :mod:`ask4help.rl.recurrent`      ``masked_gru`` (a GRU that resets at episode starts)
- :mod:`ask4help.rl.logging`        episode-metric hooks, TensorBoard and the progress bar
"""

from ask4help.rl.buffer import RolloutBuffer
from ask4help.rl.logging import EpisodeWindow, default_episode_metrics
from ask4help.rl.ppo import PPOConfig, PPOTrainer, RecurrentActorCritic
from ask4help.rl.recurrent import masked_gru
from ask4help.rl.run_dir import latest_checkpoint
from ask4help.rl.torch_helpers import seed_everything

__all__ = [
    "EpisodeWindow",
    "PPOConfig",
    "PPOTrainer",
    "RecurrentActorCritic",
    "RolloutBuffer",
    "default_episode_metrics",
    "latest_checkpoint",
    "masked_gru",
    "seed_everything",
]

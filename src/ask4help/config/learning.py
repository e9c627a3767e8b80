"""The learning configs: the built-in agent, Ask4Help's rewards, help loop and policy, the success
predictor, PPO and DAgger, and :class:`HelpSetup` (everything that defines an Ask4Help policy
besides its weights)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Annotated

from pydantic import Field

from ask4help.config.base import Finite, Fraction, NonNegFloat, NonNegInt, PosFloat, PosInt, Seed
from ask4help.errors import Ask4HelpError


# --------------------------------------------------------------------------- agents
@dataclass(frozen=True)
class AgentConfig:
    """The built-in recurrent actor-critic (``agents/objectnav_agent.py``)."""

    hidden_size: PosInt = 128  # GRU size = belief size
    cell_embed: PosInt = 8  # per MiniGrid channel (type, colour, state)
    conv_channels: tuple[PosInt, PosInt] = (16, 32)
    target_embed: PosInt = 16
    direction_embed: PosInt = 8
    feature_size: PosInt = 128


# --------------------------------------------------------------------------- Ask4Help
def _paper_fail_costs() -> tuple[float, ...]:
    return tuple(float(i + 1) for i in range(30))  # configuration i: r_fail = -(i + 1)


def graded_fail_costs(n: int = 30, lo: float = 0.02, hi: float = 100.0) -> tuple[float, ...]:
    """Fail costs ``1 + m_i`` with ``m_i`` log-spaced from ``lo`` to ``hi``: how much worse a
    failure is than one request for help (r_init_ask = -1).

    Why not the paper's 1..30: a late rescue costs about |r_init_ask| + |r_step_ask| x (its expert
    steps), ~1.1 here, so for every fail cost >= 2 rescuing each episode about to fail pays and the
    configurations differ only in what they spend on the last few percent of success (the policy
    trained on 1..30 asked ~5% at all of them). The cheap end of the trade-off (rescue only the
    episodes that are cheap to save) lies between 1.0 and ~1.3, the costly end (also ask when
    failure is merely possible) far above 2. Log spacing puts configurations in both."""
    if n < 2 or not 0 < lo < hi:
        raise Ask4HelpError(f"graded fail costs need n >= 2 and 0 < lo < hi, got n={n}, lo={lo}, hi={hi}")
    ratio = (hi / lo) ** (1.0 / (n - 1))
    return tuple(round(1.0 + lo * ratio**i, 6) for i in range(n))


@dataclass(frozen=True)
class AskRewardConfig:
    """r_t = r_fail (episode ends in failure at t) + r_init_ask (first expert step of the episode)
    + r_step_ask (every expert step) + r_success (episode ends in success at t)
    + task_reward_weight x the task env's own reward of step t (the optional dense task term; the
    paper keeps it on RoomR). One configuration per entry of ``fail_costs``.

    The defaults are the shipped recipe: the graded fail costs (:func:`graded_fail_costs`) with the
    rewards divided by the fail cost; :meth:`paper` is the paper's 1..30, unscaled."""

    fail_costs: Annotated[tuple[PosFloat, ...], Field(min_length=1)] = field(default_factory=graded_fail_costs)
    r_init_ask: Finite = -1.0
    r_step_ask: Finite = -0.01
    r_success: Finite = 0.0
    # Weight of the dense task term: the task env's own ``step()`` reward of the step, whoever acted.
    # 0 (the default): no task term, the reward is the paper's Eq. 1 alone. :meth:`roomr` (the
    # paper's RoomR recipe) or a task's default recipe (``Task.ask_rewards``) may set it.
    task_reward_weight: Finite = 0.0
    # Divide every reward of an episode by its configuration's fail cost. Each configuration's
    # optimal policy is unchanged (a positive scale of one episode's rewards), but the returns of all
    # configurations then share one range ([-1 - ..., 0]) for the one critic and the one advantage
    # normalisation, instead of 0..-101 where the costly configurations dominate every batch.
    scale_by_fail_cost: bool = True

    @classmethod
    def paper(cls, **kwargs) -> AskRewardConfig:
        """The paper's 30 configurations r_fail = -(i + 1), i = 0..29, unscaled (unless overridden)."""
        return cls(**{"fail_costs": _paper_fail_costs(), "scale_by_fail_cost": False, **kwargs})

    @classmethod
    def roomr(cls, **kwargs) -> AskRewardConfig:
        """The paper's RoomR recipe on the graded fail costs (scaled): r_init_ask = -0.5,
        r_step_ask = -0.02 and the task env's own reward as a dense term (weight 1; on
        rearrangement the drop in total energy minus the remaining energy at the end)."""
        return cls(**{"r_init_ask": -0.5, "r_step_ask": -0.02, "task_reward_weight": 1.0, **kwargs})

    @classmethod
    def per_step(cls, **kwargs) -> AskRewardConfig:
        """The graded fail costs (scaled) with help charged per expert step: r_init_ask = 0,
        r_step_ask = -0.1, so a failure at fail cost c costs as much as 10 c expert steps
        (10.2 at i = 0 to 1010 at i = 29). objectnav's and objectnav3d's recipe
        (``Task.ask_rewards``; on objectnav3d, train-ask: 12.2% expert proportion for 93% success,
        against 36.9% for 90.5% with the paper's ask costs).

        Why: the yardstick of help is the expert proportion (expert steps / steps), while the
        paper's r_init_ask = -1, r_step_ask = -0.01 charges a request 100 expert steps' worth, so
        its policy learns to ask in few episodes but then for many steps (ObjectNav, train-ask:
        2.0-21x the takeover oracle's expert proportion from 99% down to 60% success, against
        1.1-4.1x with this recipe at 1.5M frames and 0.7-4.4x at 3M, the shipped default; README,
        "Why help is charged per step on ObjectNav")."""
        return cls(**{"r_init_ask": 0.0, "r_step_ask": -0.1, **kwargs})

    @classmethod
    def single(cls, fail_cost: float = 10.0) -> AskRewardConfig:
        """The paper's single fixed reward: r_fail = -10, r_init_ask = -1, r_step_ask = -0.01."""
        return cls(fail_costs=(fail_cost,), scale_by_fail_cost=False)


@dataclass(frozen=True)
class HelpLoopConfig:
    agent_argmax: bool = False  # the agent's action: sampled from its distribution, or argmax
    budget: NonNegInt | None = None  # the expert is available for at most this many steps per episode
    step_limit: PosInt | None = None  # end episodes (as failures) after this many steps (M x N heuristic)
    # Time-aware inputs (Pardo et al., ICML 2018, "Time Limits in Reinforcement Learning"): the
    # observation carries ``elapsed`` = steps taken / horizon and, under a budget, ``budget_left`` =
    # expert steps left / budget. A time-out is charged r_fail, so without them the return is not a
    # function of what the policy observes. False = the official inputs only.
    progress_obs: bool = True
    # The agent's proposed action for this step (drawn before the help decision) as an input: the
    # policy can then veto an End the agent is about to call. Measured on train-ask with the time
    # inputs alone, nearly every remaining failure (27 of 31, 30 of 30 for configurations 9, 29)
    # was such a wrong End.
    action_obs: bool = True
    horizon: PosInt | None = None  # steps that ``elapsed`` is divided by; None = the env's max_steps


# The engines the help loop (``help/loop.py``) runs on: "batched", the task's batched engine (every env
# as arrays), or "reference", the task's envs one by one (``help/per_env_engine.py``).
ENGINES = ("batched", "reference")


@dataclass(frozen=True)
class HelpPolicyConfig:
    """The Ask4Help policy: embeddings -> MLP (in, in/2, in/4) -> GRU -> actor {agent, expert}, critic."""

    prev_ask_embed: PosInt = 6
    expert_acted_embed: PosInt = 6
    reward_config_embed: PosInt = 12
    gru_size: PosInt = 128
    success_prob_repeat: NonNegInt = 0  # 0: no success-predictor input; official code: 48
    progress_embed: PosInt = 16  # Linear(elapsed[, budget_left]) width, used when the loop observes them
    agent_action_embed: PosInt = 8  # embedding of the agent's proposed action, used when the loop observes it


# --------------------------------------------------------------------------- success predictor
@dataclass(frozen=True)
class SuccessPredictorConfig:
    """The frozen success predictor (``help/success_predictor.py``): GRU over the frozen agent's
    beliefs + MLP -> probability that the episode eventually succeeds (official code: GRU 512 ->
    512, MLP 512 -> 128 -> 32 -> 8 -> 1). Trained with BCE on the agent's own train-ask episodes."""

    # model (stored in the checkpoint's model_config, with the belief size)
    hidden_size: PosInt = 128  # GRU size
    mlp_sizes: tuple[PosInt, ...] = (128, 32, 8)  # hidden layers of the head (ReLU), then -> 1 logit
    # data: the frozen agent alone on train-ask scenes (never val)
    episodes: Annotated[int, Field(ge=2)] = 600  # train-ask episodes collected (train + holdout)
    holdout_fraction: Annotated[float, Field(gt=0, lt=1)] = (
        0.2  # of the collected episodes, for early stopping / model choice
    )
    holdout_by_scene: bool = False  # True: hold out whole train-ask scenes (honest, but few scenes)
    num_envs: PosInt = 16
    agent_argmax: bool = False  # the agent acts as in the help loop (HelpLoopConfig.agent_argmax)
    val_episodes: PosInt | None = None  # fixed val episodes for the reported metrics (None: all)
    # optimisation
    lr: PosFloat = 1e-3
    epochs: PosInt = 40  # at most; early stopping on the holdout BCE
    patience: PosInt = 6  # epochs without holdout improvement before stopping
    batch_size: PosInt = 32  # episodes per minibatch
    balance_classes: bool = False  # BCE pos_weight = negative/positive steps (probabilities lose calibration)
    max_grad_norm: PosFloat = 1.0
    seed: Seed = 0


# --------------------------------------------------------------------------- PPO
@dataclass
class PPOConfig:
    """Every PPO default lives here. Step counts are environment steps summed over all envs."""

    total_steps: PosInt = 1_000_000
    num_envs: PosInt = 8
    num_steps: PosInt = 64  # rollout length per env
    lr: PosFloat = 3e-4
    anneal_lr: bool = True  # linear to 0 over total_steps
    adam_eps: PosFloat = 1e-5
    gamma: Fraction = 0.99
    gae_lambda: Fraction = 0.95
    clip_coef: PosFloat = 0.1
    clip_vloss: bool = True
    vf_coef: NonNegFloat = 0.5
    ent_coef: NonNegFloat = 0.01
    max_grad_norm: PosFloat = 0.5
    update_epochs: PosInt = 4
    num_minibatches: PosInt = 1  # splits the ENVS (or the seq_len chunks): each minibatch holds whole sequences
    # Replay length of the recurrent update. None: every env's whole rollout is one sequence from
    # the state at the rollout start (CleanRL's LSTM PPO). An int L (dividing num_steps): the rollout
    # is cut into num_steps / L chunks per env, each replayed from the recurrent state the policy
    # had there during the rollout (stored per step; R2D2's "stored state"), so back-propagation
    # through time is truncated to L steps and a minibatch is L sequential steps over more
    # sequences: on CPU the replay's cost is mostly per step, not per sequence (BENCHMARKS.md).
    seq_len: PosInt | None = None
    # with seq_len: before every epoch after the first, recompute the chunks' starting states by
    # replaying the rollout with the current weights (no gradient), instead of the states the
    # rollout stored, which go stale as the weights move (R2D2 answers that with a burn-in).
    # Measured (BENCHMARKS.md): without it 2 of 2 Ask4Help runs at 16 envs collapsed to never
    # asking, with it 0 of 2; it costs 14% of the chunked update
    refresh_chunk_states: bool = True
    norm_adv: bool = True
    # Normalise advantages per value of this integer observation (e.g. "reward_config"), with the
    # statistics of the whole rollout, instead of per minibatch: every group then weighs the same in
    # the policy gradient, whatever the scale of its returns (groups with fewer than
    # ``adv_norm_min_group`` valid steps in the rollout use the rollout-wide statistics).
    adv_norm_key: str | None = None
    adv_norm_min_group: PosInt = 32
    # rewards are multiplied by this for learning (logged returns stay unscaled); keeps the value
    # loss from dominating the clipped gradient when returns are large
    reward_scale: PosFloat = 1.0
    target_kl: PosFloat | None = None  # stop the epochs early when approx KL exceeds it
    seed: Seed = 0
    checkpoint_every: NonNegInt = 100_000  # env steps; 0 = only the final checkpoint
    log_every: NonNegInt = 10_000  # env steps; 0 = every update
    episode_window: PosInt = 100  # episodes averaged for the logged episode statistics
    # torch intra-op threads (0 = leave torch's setting). Small recurrent policies on CPU are
    # often MUCH faster with 1: with 2 threads on a busy 2-core machine a toy run was 70x slower.
    torch_threads: NonNegInt = 0
    # collect the next rollout in a forked process while the update trains on this one (rl/overlap.py):
    # both cores busy, the rollout acting with weights one update old (APPO's lag); CPU only
    overlap: bool = False

    def batch_size(self, world_size: int = 1) -> int:
        return self.num_envs * self.num_steps * world_size

    def num_updates(self, world_size: int = 1) -> int:
        return self.total_steps // self.batch_size(world_size)

    def validate(self) -> None:
        if self.num_envs < 1 or self.num_steps < 1:
            raise Ask4HelpError("PPO needs num_envs >= 1 and num_steps >= 1")
        if self.num_minibatches < 1 or self.num_envs % self.num_minibatches:
            raise Ask4HelpError(
                f"num_envs ({self.num_envs}) must be a multiple of "
                f"num_minibatches ({self.num_minibatches}): minibatches split envs"
            )
        if self.seq_len is not None and self.num_steps % self.seq_len:
            raise Ask4HelpError(
                f"seq_len ({self.seq_len}) must divide num_steps ({self.num_steps}): "
                "the update cuts each env's rollout into chunks of seq_len steps"
            )
        if self.num_updates() < 1:
            raise Ask4HelpError(
                f"total_steps ({self.total_steps}) is smaller than one rollout "
                f"(num_envs * num_steps = {self.batch_size()})"
            )


# Measured here (see README): the official lr 3e-4 with one minibatch and value clipping learns
# far too slowly on CPU budgets; lr 1e-3, 4 minibatches and an unclipped value loss learn the tiny
# task ~3x faster.
AGENT_PPO = PPOConfig(
    total_steps=2_400_000,
    num_envs=16,
    num_steps=64,
    lr=1e-3,
    num_minibatches=4,
    clip_vloss=False,
    checkpoint_every=200_000,
    torch_threads=1,
)


# --------------------------------------------------------------------------- DAgger (train-agent --algo dagger)
@dataclass(frozen=True)
class DAggerConfig:
    """Every DAgger default (``agents/dagger.py``). Step counts are env steps summed over all envs.
    A task may carry its own (``AgentSpec.dagger``); these are the rearrangement agent's (shipped)."""

    total_steps: PosInt = 400_000
    num_envs: PosInt = 16
    num_steps: PosInt = 64  # rollout length per env (= back-propagation length)
    lr: PosFloat = 1e-3
    adam_eps: PosFloat = 1e-5
    epochs: PosInt = 2  # passes over each rollout
    num_minibatches: PosInt = 1  # each pass splits the ENVS into this many minibatches (whole sequences)
    max_grad_norm: PosFloat = 0.5
    teacher_forcing_steps: NonNegInt = 200_000  # beta: 1 -> final_beta linearly over these env steps, then final_beta
    final_beta: Fraction = 0.0  # the teacher's share of executed actions once the schedule is over
    seed: Seed = 0
    checkpoint_every: NonNegInt = 25_000  # env steps; 0 = only the final model
    torch_threads: NonNegInt = 1
    teacher: str = "expert"  # who labels the states: the task's expert, or one of its AgentSpec.teachers
    replay_rollouts: PosInt = 1  # each update trains on the newest rollout and the ones before it, this many in all
    shift_pixels: NonNegInt = 0  # augmentation: each image frame of a minibatch moved by up to this many pixels


# 3D ObjectNav (pixels): the rearrangement defaults give the CNN 2 gradient steps per 1,024 frames
# collected, too few. Measured on objectnav3d-tiny (30k env steps, beta 1 -> 0 over 10k, one core),
# success of the last 200 training episodes (label accuracy): 2 full-batch epochs 7% (41%), 8
# full-batch epochs 76% (74%), 4 epochs x 4 minibatches 98.5% (87%) in 133 s. On objectnav3d itself
# (400k env steps) these reach 18% val success, the old ones 0.3%. See README, "The 3D ObjectNav task".
OBJECTNAV3D_DAGGER = DAggerConfig(epochs=4, num_minibatches=4, checkpoint_every=50_000)


# Official Ask4Help config (rollout 64, 4 epochs, clip 0.1, entropy 0.01, grad norm 0.5), except
# lr 1e-3, 4 minibatches and an unclipped value loss (unscaled returns reach -30 or -101: a value
# clipped to move 0.1 per update cannot follow them), as for the agent. 1.5M frames: measured on
# train-ask, 600k frames gave a policy whose expert proportion hardly depended on the reward
# configuration. Overlapped rollouts (rl/overlap.py, both cores): measured on objectnav's per-step
# recipe, 1.5M frames, seeds 0 and 1, train-ask calibration against the takeover oracle, they learn
# as well per frame as the sequential loop (README, "Overlapped rollouts") in ~0.6x its time; CPU
# only (the CLI turns it off with --device cuda).
HELP_PPO = replace(AGENT_PPO, total_steps=1_500_000, checkpoint_every=100_000, overlap=True)


# --------------------------------------------------------------------------- an Ask4Help policy's setup
@dataclass(frozen=True)
class HelpSetup:
    """Everything that defines an Ask4Help policy besides its weights (stored in its checkpoint)."""

    task: str = "objectnav"
    rewards: AskRewardConfig = field(default_factory=AskRewardConfig)
    loop: HelpLoopConfig = field(default_factory=HelpLoopConfig)
    policy: HelpPolicyConfig = field(default_factory=HelpPolicyConfig)

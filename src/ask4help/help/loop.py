"""The help loop: at every step a helper decides who takes *this* step's action.

:class:`HelpVectorEnv` runs ``num_envs`` task episodes side by side with a frozen agent and an
expert, over a :class:`~ask4help.rl.batched_engine.BatchedEngine`: the task's own batched engine
(``Task.engine``: every env as rows of arrays), or, for any task, the generic
:class:`~ask4help.help.per_env_engine.PerEnvEngine` over its per-env gymnasium envs (the
``reference`` engine, whose expert is any :class:`~ask4help.experts.base.Expert`). It is a gymnasium
``VectorEnv`` whose *action* is the help decision per env (``AGENT = 0``, ``EXPERT = 1``) and whose
*observation* is what an Ask4Help policy reads:

* ``beliefs``: the frozen agent's recurrent hidden state after seeing the current observation,
* ``prev_ask``: the help decision of the previous step (0 at episode start),
* ``expert_acted``: whether the expert executed the previous step (0 at episode start; differs
  from ``prev_ask`` when a help budget denied the request),
* ``reward_config``: the episode's reward-configuration index (sampled per episode from a seeded
  RNG in training, or fixed by the caller),
* ``success_prob`` (only with a success predictor): its probability of eventual success,
* ``agent_action`` (with ``HelpLoopConfig.action_obs``): the action the agent proposes for this
  step (already drawn; it executes unless the expert takes the step),
* ``elapsed`` (with ``HelpLoopConfig.progress_obs``): steps taken in the episode / horizon (the
  engine's ``max_steps``, or ``HelpLoopConfig.horizon``), clipped to 1,
* ``budget_left`` (with ``progress_obs`` and a budget): expert steps still available / budget.

The last two make the help problem Markov in what the policy observes: the task's step limit ends
an episode in a charged failure, and the budget caps help, so the value of asking depends on how
much time and budget remain (Pardo et al., 2018).

Each step: the agent's action was computed when the observation arrived (one batched forward
over all envs; sampled from its distribution, or argmax); where the decision is EXPERT (and the
budget allows) the engine's expert is asked for its action, only there; the chosen actions
execute; the agent then reads the new observations and its recurrent state advances, whoever
acted. Who acted is recorded per step (``finished_who`` gives each finished episode's record;
``last_actions`` / ``last_expert_acts`` the latest step's executed actions and whose they were), and
the help metrics of each episode (expert steps, longest expert span, help requests, whether the
last step was the expert's) are running counters per env. Episodes end on the task's End or step
limit; the engine then resets the env itself (SAME_STEP autoreset: the returned observation is the
next episode's first); the loop's own step limit (``HelpLoopConfig.step_limit``, the M x N
heuristic) restarts it. A time-out is reported as *terminated*: it is a failure charged with
r_fail, not a cut-off to bootstrap over. The task's own episode metrics (``Task.metric_keys``) are
whatever the engine's :class:`~ask4help.rl.batched_engine.BatchStep` carries in ``metrics``.

**Agent noise.** ``episode`` (the default of every evaluation): common random numbers
(:mod:`ask4help.help.noise`): each draw of an episode (the agent's action, a sampled help decision,
Naive Helper's coin, a stochastic expert's seed) is a function of the episode's key (the reset seed,
the split and the episode's identity: its ticket's ``LoopOptions.episode_ids`` entry, or its place ``i + k * N``) and
of the step, so an episode plays the same whatever runs beside it. ``batch`` (training): the whole
batch's actions in one ``torch.multinomial`` call on one seeded generator.

**Equivalence.** Fed the same episodes, asks and seed, the loop over a task's batched engine gives
exactly what it gives over the per-env envs, step for step (``tests/test_batched_help_loop.py``).
The frozen agent lives here, outside the Ask4Help policy, so its weights can never reach an
optimizer; it runs under ``torch.no_grad`` in eval mode.
"""

from __future__ import annotations

from dataclasses import fields, replace

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from ask4help.agents.base import FrozenAgent
from ask4help.agents.feature_cache import EncoderFeatureCache, agent_splits_encoder, engine_offers_ids
from ask4help.config import AskRewardConfig, HelpLoopConfig
from ask4help.errors import Ask4HelpError
from ask4help.help.noise import STREAM_EXPERT, episode_key, sample_actions, stream_seed
from ask4help.help.rewards import ask_rewards
from ask4help.help.terms import (
    AGENT,
    AGENT_NOISE,
    EXPERT,
    LoopOptions,
    _default_obs_to_tensor,
    policy_observation_space,
)
from ask4help.rl.batched_engine import BatchedEngine

_COUNTERS = ("steps", "expert_steps", "run", "longest", "requests")  # per env, this episode


class HelpVectorEnv(gym.vector.VectorEnv):
    """The help loop over ``engine`` (a task's batched engine, or a :class:`PerEnvEngine` over its
    envs) with the frozen ``agent``; ``options`` (or keyword overrides of its fields) say how it runs."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        engine: BatchedEngine,
        agent: FrozenAgent,
        rewards: AskRewardConfig = AskRewardConfig(),
        loop: HelpLoopConfig = HelpLoopConfig(),
        success_predictor=None,
        options: LoopOptions = LoopOptions(),
        **overrides,
    ):
        unknown = set(overrides) - {f.name for f in fields(LoopOptions)}
        if unknown:
            raise TypeError(f"HelpVectorEnv got unknown options: {', '.join(sorted(unknown))}")
        options = replace(options, **overrides)
        if options.agent_noise not in AGENT_NOISE:
            raise Ask4HelpError(
                f"unknown agent noise {options.agent_noise!r}; expected one of: {', '.join(AGENT_NOISE)}"
            )
        if int(engine.num_actions) != int(agent.num_actions):
            raise Ask4HelpError(
                f"the agent has {agent.num_actions} actions, the task {int(engine.num_actions)}: "
                "they must be the same action set"
            )
        self.options, self.agent_noise = options, options.agent_noise
        self.engine = engine
        self.num_envs = int(engine.num_envs)
        self.device = torch.device(options.device)
        self.agent = agent.eval().to(self.device)
        self.rewards, self.loop = rewards, loop
        self.success_predictor = success_predictor
        if success_predictor is not None:
            success_predictor.to(self.device)
        self.fixed_reward_config, self.log_by_config = options.fixed_reward_config, options.log_by_config
        self.num_configs = len(rewards.fail_costs)
        self._ticket_options(engine, options, loop)
        self._obs_to_tensor = options.obs_to_tensor or _default_obs_to_tensor
        # the agent's encoder features looked up per observation id (ask4help.agents.feature_cache):
        # only where the engine names its observations and the agent's encoder is separable
        self.feature_cache = None
        if options.feature_cache and engine_offers_ids(engine) and agent_splits_encoder(self.agent):
            self.feature_cache = EncoderFeatureCache(
                self.agent.encode, engine.observations_of, self._obs_to_tensor, engine.num_observation_ids, self.device
            )
        self.horizon = loop.horizon or int(engine.max_steps) or None
        self.single_observation_space = policy_observation_space(
            agent, self.num_configs, loop, success_predictor is not None
        )
        self.single_action_space = spaces.Discrete(2)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._rng = np.random.default_rng(0)
        self._torch_gen = torch.Generator(device=self.device).manual_seed(0)
        self._dense = rewards.task_reward_weight != 0.0
        self.metric_keys = tuple(getattr(engine, "metric_keys", ()))
        self.finished_who: dict[int, list[bool]] = {}  # who acted, per episode finished at the last step
        self._noise_seed = 0  # agent_noise="episode": the seed of the episode keys (the reset seed)
        self._seed_expert = getattr(engine, "seed_episode", None)  # an engine whose expert draws per episode
        self._new_records()

    def _ticket_options(self, engine, options: LoopOptions, loop: HelpLoopConfig) -> None:
        """The reward configuration(s) and step limits: one for every episode, or one per ticket of
        the engine's deal (lanes of several operating points; the engine must name its tickets)."""
        fixed = options.fixed_reward_config
        per_ticket = any(
            x is not None and not isinstance(x, (int, np.integer))
            for x in (fixed, options.episode_ids, options.step_limits, options.noise_seeds)
        )
        if per_ticket and getattr(engine, "ticket", None) is None:
            raise Ask4HelpError(
                "per-ticket lane options (reward configs, ids, step limits, seeds) need an engine that plays "
                "a Deal (ask4help.rl.deals.Deal) and names each env's ticket"
            )
        if fixed is not None:
            self._fixed_configs = np.asarray(fixed, dtype=np.int64).reshape(-1)
            if self._fixed_configs.min() < 0 or self._fixed_configs.max() >= self.num_configs:
                raise ValueError(f"reward config {fixed} out of range 0..{self.num_configs - 1}")
        self._step_limits = None  # per env: the loop's own step limit (HelpLoopConfig.step_limit, or its ticket's)
        self._ticket_limits = None  # per ticket (lanes)
        none = np.iinfo(np.int64).max
        if options.step_limits is not None:
            limits = [none if s is None else int(s) for s in options.step_limits]
            self._ticket_limits = np.array(limits, dtype=np.int64)
            self._step_limits = np.full(self.num_envs, none, dtype=np.int64)
        elif loop.step_limit is not None:
            self._step_limits = np.full(self.num_envs, int(loop.step_limit), dtype=np.int64)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._torch_gen = torch.Generator(device=self.device).manual_seed(seed)
            self._noise_seed = seed
        task_obs = self.engine.reset(seed=seed)
        if self.loop.progress_obs and self.horizon is None:  # a per-env env may set its step limit at reset
            self.horizon = int(self.engine.max_steps) or None
            if self.horizon is None:
                raise Ask4HelpError(
                    "the help loop's elapsed-time input needs the episode step limit: the env has no "
                    "max_steps or spec.max_episode_steps; set HelpLoopConfig.horizon (or "
                    "progress_obs=False)"
                )
        b = self.num_envs
        self._new_records()
        self._start_episodes(np.arange(b))
        self.agent_state = self.agent.initial_state(b).to(self.device)
        self.pred_state = None
        if self.success_predictor is not None:
            self.pred_state = self.success_predictor.initial_state(b).to(self.device)
        self.prev_ask = np.zeros(b, dtype=np.int64)
        self.expert_acted = np.zeros(b, dtype=np.int64)
        self.reward_config = self._draw_configs(np.arange(b))
        for k in _COUNTERS:
            setattr(self, k, np.zeros(b, dtype=np.int64))
        self.last_expert = np.zeros(b, dtype=bool)  # the expert acted at the episode's latest step
        self.task_return = np.zeros(b, dtype=np.float64)
        self._read_observations(task_obs, np.ones(b, dtype=bool))
        return self._observation(), {}

    def step(self, ask):
        ask = np.asarray(ask, dtype=np.int64).reshape(self.num_envs)
        if not ((ask == AGENT) | (ask == EXPERT)).all():
            raise ValueError(f"help decisions must be 0 (agent) or 1 (expert), got {ask.tolist()}")
        want = ask == EXPERT
        expert_acts = want if self.loop.budget is None else want & (self.expert_steps < self.loop.budget)
        first = expert_acts & (self.expert_steps == 0)
        actions = np.where(expert_acts, self.engine.expert_actions(expert_acts), self.agent_action)
        self.last_actions, self.last_expert_acts = actions, expert_acts  # what this step executed, and whose
        # the episode's help record, as running counters
        self.steps += 1
        self.expert_steps += expert_acts
        self.requests += expert_acts & ~self.last_expert
        self.run = np.where(expert_acts, self.run + 1, 0)
        np.maximum(self.longest, self.run, out=self.longest)
        self.last_expert = expert_acts
        if int(self.steps.max()) > self._who.shape[1]:  # longer than the engine's step limit said
            self._who = np.concatenate([self._who, np.zeros_like(self._who)], axis=1)
        self._who[np.arange(self.num_envs), self.steps - 1] = expert_acts

        out = self.engine.step(actions)
        self.task_return += out.reward
        ended = out.terminated | out.truncated
        cut = np.zeros_like(ended)
        if self._step_limits is not None:  # the M x N heuristic: a failure, whatever the task says
            cut = ~ended & (self.steps >= self._step_limits)
        done = ended | cut
        succeeded = done & ~cut & (out.success == 1.0)
        reward = ask_rewards(
            self.rewards, self.reward_config, expert_acts, first, done & ~succeeded, succeeded, out.reward
        )
        infos = self._infos(done, cut, out) if done.any() else {}

        task_obs = out.obs
        if cut.any():
            self.engine.restart(np.flatnonzero(cut))
            task_obs = self.engine.observations()
        self.prev_ask = np.where(done, 0, ask)
        self.expert_acted = np.where(done, 0, expert_acts.astype(np.int64))
        self.finished_who = {int(i): self._who[i, : self.steps[i]].tolist() for i in np.flatnonzero(done)}
        self.finished_ticket = {int(i): int(self._ticket[i]) if self._fresh[i] else -1 for i in np.flatnonzero(done)}
        if done.any():
            self._start_episodes(np.flatnonzero(done))
            for k in _COUNTERS:
                getattr(self, k)[done] = 0
            self.last_expert = self.last_expert & ~done
            self.task_return[done] = 0.0
            idx = np.flatnonzero(done)
            self.reward_config[idx] = self._draw_configs(idx)
        self._read_observations(task_obs, done)
        return self._observation(), reward.astype(np.float64), done, np.zeros(self.num_envs, dtype=bool), infos

    @property
    def episode_steps(self) -> np.ndarray:
        """(B,): steps already taken in each env's current episode."""
        return self.steps.copy()

    @property
    def who(self) -> list[list[bool]]:
        """Per env, per step of its current episode: True where the expert acted."""
        return [self._who[i, :n].tolist() for i, n in enumerate(self.steps.tolist())]

    # ------------------------------------------------------------------ internals
    def _new_records(self) -> None:
        """Empty who-records, episode counts and (under episode noise) episode keys."""
        b = self.num_envs
        self._who = np.zeros((b, max(int(self.engine.max_steps), 1)), dtype=bool)
        self.finished_who = {}
        self.finished_ticket: dict[int, int] = {}  # the ticket of each episode finished at the last step (-1: replay)
        self._started = np.zeros(b, dtype=np.int64)  # episodes each env has started
        self._ticket = np.full(b, -1, dtype=np.int64)  # each env's ticket of the engine's deal (-1: none)
        self._fresh = np.zeros(b, dtype=bool)  # whether it is the ticket's first deal
        self._keys = np.zeros(b, dtype=np.uint64)  # each env's current episode key (episode noise)

    @property
    def noise_keys(self) -> np.ndarray | None:
        """(B,) uint64: each env's current episode key, what its draws are functions of (with the step),
        under episode noise; None under batch noise."""
        return self._keys.copy() if self.agent_noise == "episode" else None

    def _start_episodes(self, idx: np.ndarray) -> None:
        """Envs ``idx`` start an episode: each takes its ticket's reward configuration and step limit
        (lanes). Under episode noise each one gets its key: its ticket's ``LoopOptions.episode_ids``
        entry, or ``#(i + k * N)`` for env i's k-th episode without ids; an engine whose expert draws
        (``seed_episode``) seeds it from the key."""
        tickets = getattr(self.engine, "ticket", None)
        if tickets is not None:
            self._ticket[idx] = tickets[idx]
            self._fresh[idx] = self.engine.fresh[idx]
        if self._ticket_limits is not None:
            self._step_limits[idx] = self._ticket_limits[self._ticket[idx]]
        ids, seeds = self.options.episode_ids, self.options.noise_seeds
        for i in idx.tolist():
            k = int(self._started[i])
            self._started[i] += 1
            if self.agent_noise != "episode":
                continue
            t = int(self._ticket[i])
            identity = ids[t] if ids is not None else f"#{i + k * self.num_envs}"
            key = episode_key(self._noise_seed if seeds is None else seeds[t], self.options.split, identity)
            self._keys[i] = key
            if self._seed_expert is not None:
                self._seed_expert(i, stream_seed(key, STREAM_EXPERT))

    @property
    def tickets(self) -> np.ndarray:
        """(B,) each env's ticket of the engine's deal (-1 where the envs draw their own episodes)."""
        return self._ticket.copy()

    def _draw_configs(self, idx: np.ndarray) -> np.ndarray:
        """The reward configurations of envs ``idx``' new episodes: the fixed one (or their tickets'),
        or drawn from the loop's seeded generator (numpy's bounded integers give the same stream as
        single draws)."""
        if self.fixed_reward_config is not None:
            if self._fixed_configs.size == 1:
                return np.full(len(idx), self._fixed_configs[0], dtype=np.int64)
            return self._fixed_configs[self._ticket[idx]]
        return self._rng.integers(self.num_configs, size=len(idx)).astype(np.int64)

    @torch.no_grad()
    def _read_observations(self, task_obs: dict[str, np.ndarray], episode_start: np.ndarray) -> None:
        """One batched agent forward over the new observations: logits, beliefs, its action."""
        self.task_obs = task_obs
        start = torch.as_tensor(episode_start)
        if self.device.type != "cpu":
            start = start.to(self.device)
        if self.feature_cache is not None:
            features = self.feature_cache.features(self.engine.observation_ids())
            out = self.agent.step_features(features, self.agent_state, start)
        else:
            tensors = self._obs_to_tensor(task_obs)
            if self.device.type != "cpu":
                tensors = {k: v.to(self.device, non_blocking=True) for k, v in tensors.items()}
            out = self.agent.step(tensors, self.agent_state, start)
        self.agent_state = out.state
        self.agent_logits = out.logits
        self.beliefs = out.beliefs
        if self.loop.agent_argmax:
            action = out.logits.argmax(-1)
        elif self.agent_noise == "episode":  # each env's draw for this step, from its episode's key
            probs = torch.softmax(out.logits.double(), -1).cpu().numpy()
            action = torch.from_numpy(sample_actions(probs, self._keys, self.steps))
        else:
            probs = torch.softmax(out.logits.double(), -1)
            action = torch.multinomial(probs, 1, generator=self._torch_gen).squeeze(-1)
        self.agent_action = action.cpu().numpy().astype(np.int64)
        if self.success_predictor is not None:
            prob, self.pred_state = self.success_predictor.step(out.beliefs, self.pred_state, start)
            self.success_prob = prob.reshape(-1, 1).float().cpu().numpy()

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {
            "beliefs": self.beliefs.float().cpu().numpy(),
            "prev_ask": self.prev_ask,
            "expert_acted": self.expert_acted,
            "reward_config": self.reward_config.copy(),  # changed in place at the next episode ends
        }
        if self.success_predictor is not None:
            obs["success_prob"] = self.success_prob
        if self.loop.action_obs:
            obs["agent_action"] = self.agent_action
        if self.loop.progress_obs:
            obs["elapsed"] = np.minimum(self.steps.astype(np.float32) / self.horizon, 1.0).reshape(-1, 1)
            if self.loop.budget is not None:
                left = np.maximum(self.loop.budget - self.expert_steps, 0) / max(self.loop.budget, 1)
                obs["budget_left"] = left.astype(np.float32).reshape(-1, 1)
        return obs

    def _infos(self, done: np.ndarray, cut: np.ndarray, out) -> dict:
        """The finished episodes' metrics: one float64 array per metric with a ``_name`` mask of the
        envs that report it (gymnasium's vector-info layout)."""
        n = np.maximum(self.steps, 1)
        success = np.where(cut, 0.0, out.success.astype(np.float64))
        asked = self.expert_steps > 0
        metrics = {
            "success": success,
            "spl": np.where(cut, 0.0, out.spl.astype(np.float64)),
            "episode_length": out.episode_length.astype(np.float64),
            "dist_to_target": out.dist_to_target.astype(np.float64),
            **{k: np.asarray(v, dtype=np.float64) for k, v in out.metrics.items()},
            "expert_proportion": self.expert_steps / n,
            "expert_actions": self.expert_steps.astype(np.float64),
            "asked_at_all": asked.astype(np.float64),
            "longest_expert_span": self.longest.astype(np.float64),
            "help_requests": self.requests.astype(np.float64),
        }
        metrics["interruptions"] = metrics["help_requests"]
        metrics["handback_success"] = ((success == 1.0) & asked & ~self.last_expert).astype(np.float64)
        metrics["reward_config"] = self.reward_config.astype(np.float64)
        if self._dense:
            metrics["task_return"] = self.task_return.copy()
        block: dict[str, np.ndarray] = {}
        for k, v in metrics.items():
            block[k] = np.where(done, v, 0.0)
            block["_" + k] = done.copy()
        if self.log_by_config:
            for c in np.unique(self.reward_config[done]).tolist():
                mask = done & (self.reward_config == c)
                for k in ("success", "expert_proportion"):
                    block[f"config_{c:02d}/{k}"] = np.where(mask, metrics[k], 0.0)
                    block[f"_config_{c:02d}/{k}"] = mask
        return {"episode_metrics": block, "_episode_metrics": done.copy()}

    @property
    def envs(self) -> list[gym.Env]:
        """The per-env envs of a :class:`PerEnvEngine` (AttributeError for an engine without)."""
        return self.engine.envs

    # ------------------------------------------------------------------ exact resume
    @property
    def can_save_state(self) -> bool:
        """Whether the engine can save its state (a per-env engine: whether every env can)."""
        return bool(getattr(self.engine, "can_save_state", True))

    def get_state(self) -> list:
        return [
            {
                "engine": self.engine.get_state(),
                "agent_state": self.agent_state.cpu().tolist(),
                "pred_state": None if self.pred_state is None else self.pred_state.cpu().tolist(),
                "agent_action": self.agent_action.tolist(),
                "agent_logits": self.agent_logits.cpu().tolist(),
                "beliefs": self.beliefs.cpu().tolist(),
                "task_obs": {k: v.tolist() for k, v in self.task_obs.items()},
                "success_prob": None if self.success_predictor is None else self.success_prob.tolist(),
                "prev_ask": self.prev_ask.tolist(),
                "expert_acted": self.expert_acted.tolist(),
                "reward_config": self.reward_config.tolist(),
                "counters": {k: getattr(self, k).tolist() for k in _COUNTERS},
                "last_expert": self.last_expert.tolist(),
                "task_return": self.task_return.tolist(),
                "rng": self._rng.bit_generator.state,
                "torch_gen": self._torch_gen.get_state().tolist(),
                "noise_seed": self._noise_seed,
                "started": self._started.tolist(),
                "keys": [str(k) for k in self._keys.tolist()],
                "tickets": self._ticket.tolist(),
                "fresh": self._fresh.tolist(),
                "who": self.who,
            }
        ]

    def set_state(self, states: list) -> None:
        (s,) = states
        if "engine" not in s:  # the per-env loop's state before there was one loop
            raise Ask4HelpError(
                "this help-loop state was saved by an ask4help before the one help loop (its envs' "
                "states without an engine's); continue that run with the version that made it"
            )
        self.engine.set_state(s["engine"])
        dev = self.device
        self.agent_state = torch.tensor(s["agent_state"], dtype=torch.float32, device=dev)
        self.pred_state = (
            None if s["pred_state"] is None else torch.tensor(s["pred_state"], dtype=torch.float32, device=dev)
        )
        self.prev_ask = np.array(s["prev_ask"], dtype=np.int64)
        self.expert_acted = np.array(s["expert_acted"], dtype=np.int64)
        self.reward_config = np.array(s["reward_config"], dtype=np.int64)
        for k in _COUNTERS:
            setattr(self, k, np.array(s["counters"][k], dtype=np.int64))
        self.last_expert = np.array(s["last_expert"], dtype=bool)
        self.task_return = np.array(s["task_return"], dtype=np.float64)
        self._rng.bit_generator.state = s["rng"]
        self._torch_gen.set_state(torch.tensor(s["torch_gen"], dtype=torch.uint8))
        if "started" in s:  # states saved before episode noise and who-records existed have neither
            self._noise_seed = int(s["noise_seed"])
            self._started = np.array(s["started"], dtype=np.int64)
            width = max([self._who.shape[1], *(len(row) for row in s["who"])])
            self._who = np.zeros((self.num_envs, width), dtype=bool)
            for i, row in enumerate(s["who"]):
                self._who[i, : len(row)] = row
            if "keys" in s:
                self._keys = np.array([int(k) for k in s["keys"]], dtype=np.uint64)
        if "tickets" in s:
            self._ticket = np.array(s["tickets"], dtype=np.int64)
            self._fresh = np.array(s["fresh"], dtype=bool)
            if self._ticket_limits is not None:
                self._step_limits = self._ticket_limits[self._ticket]
        self.agent_action = np.array(s["agent_action"], dtype=np.int64)
        self.agent_logits = torch.tensor(s["agent_logits"], dtype=torch.float32, device=dev)
        self.beliefs = torch.tensor(s["beliefs"], dtype=torch.float32, device=dev)
        if s["success_prob"] is not None:
            self.success_prob = np.array(s["success_prob"], dtype=np.float32)
        example = getattr(self, "task_obs", None) or self.engine.observations()
        self.task_obs = {k: np.array(v, dtype=example[k].dtype) for k, v in s["task_obs"].items()}

    def close_extras(self, **kwargs):
        close = getattr(self.engine, "close", None)
        if close is not None:
            close()


__all__ = ["HelpVectorEnv"]

"""The help loop: at every step a helper decides who takes *this* step's action.

:class:`HelpVectorEnv` runs ``num_envs`` task episodes side by side with a frozen agent and an
expert. It is a gymnasium ``VectorEnv`` whose *action* is the help decision per env
(``AGENT = 0``, ``EXPERT = 1``) and whose *observation* is what an Ask4Help policy reads:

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
  env's ``max_steps``, or ``HelpLoopConfig.horizon``), clipped to 1,
* ``budget_left`` (with ``progress_obs`` and a budget): expert steps still available / budget.

The last two make the help problem Markov in what the policy observes: the task's step limit ends
an episode in a charged failure, and the budget caps help, so the value of asking depends on how
much time and budget remain (Pardo et al., 2018).

Each step: the agent's action was computed when the observation arrived (one batched forward
over all envs; sampled from its distribution, or argmax); where the decision is EXPERT (and the
budget allows) the expert is queried for the env's current state, only there; the chosen actions
execute; the agent then reads the new observations and its recurrent state advances, whoever
acted. Who acted is recorded per step, so every help metric is exact. Episodes end on the task's
End or step limit; the env then resets itself (gymnasium SAME_STEP autoreset: the returned
observation is the next episode's first). A task time-out is reported as *terminated*: it is a
failure charged with r_fail, not a cut-off to bootstrap over.

Any task env works (see ``ask4help.tasks`` for the contract): at an episode's end the loop reads
``info["success"]`` (and SPL, distance to target and the task's own metrics where given) through
:func:`episode_metrics`; with ``episodes``, env i plays its scheduled episodes in order through
``env.reset(**reset_kwargs(episode))``; ``get_state`` / ``set_state`` are found through wrappers
and are optional (:attr:`HelpVectorEnv.can_save_state`).

The frozen agent lives here, outside the Ask4Help policy, so its weights can never reach an
optimizer; it runs under ``torch.no_grad`` in eval mode.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from ask4help.agents.base import FrozenAgent
from ask4help.config import AskRewardConfig, HelpLoopConfig
from ask4help.errors import Ask4HelpError
from ask4help.experts.base import Expert
from ask4help.help.rewards import ask_rewards
from ask4help.tasks import episode_metrics

AGENT, EXPERT = 0, 1
HELP_METRICS = (
    "success",
    "spl",
    "episode_length",
    "dist_to_target",
    "expert_proportion",
    "expert_actions",
    "asked_at_all",
    "longest_expert_span",
    "help_requests",
)
# what a person serving the agent bears, per episode: separate help requests (= help_requests), and
# whether the agent finished the job itself after the expert's last step (a successful hand-back)
BURDEN_METRICS = ("interruptions", "handback_success")
# how the agent's actions are drawn: "batch", one generator for all envs (training, and evaluation by
# default); "episode", one generator per episode, seeded by (seed, the episode's index in the list), so
# an episode's agent randomness is the same whatever the helper, the batch or the other episodes do
AGENT_NOISE = ("batch", "episode")


def episode_noise_seed(seed: int, index: int) -> int:
    """The agent-noise seed of episode ``index`` of an evaluation list under seed ``seed``."""
    return zlib.crc32(f"oracle/{seed}/{index}".encode()) & 0x7FFFFFFF


def episode_help_metrics(expert_steps: Sequence[bool]) -> dict[str, float]:
    """Help metrics of one episode from its per-step record of who acted (True = expert)."""
    flags = np.asarray(expert_steps, dtype=bool)
    n = len(flags)
    longest = run = requests = 0
    prev = False
    for f in flags:
        run = run + 1 if f else 0
        longest = max(longest, run)
        requests += int(f and not prev)
        prev = f
    return {
        "expert_proportion": float(flags.sum() / n) if n else 0.0,
        "expert_actions": float(flags.sum()),
        "asked_at_all": float(flags.any()),
        "longest_expert_span": float(longest),
        "help_requests": float(requests),
    }


class HelpVectorEnv(gym.vector.VectorEnv):
    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        envs: Sequence[gym.Env],
        agent: FrozenAgent,
        expert: Expert,
        rewards: AskRewardConfig = AskRewardConfig(),
        loop: HelpLoopConfig = HelpLoopConfig(),
        obs_to_tensor: Callable | None = None,
        success_predictor=None,
        fixed_reward_config: int | None = None,
        log_by_config: bool = True,
        episodes: Sequence[Sequence[Any]] | None = None,
        reset_kwargs: Callable[[Any], dict] | None = None,
        metric_keys: Sequence[str] = (),
        agent_noise: str = "batch",
    ):
        if agent_noise not in AGENT_NOISE:
            raise Ask4HelpError(f"unknown agent noise {agent_noise!r}; expected one of: {', '.join(AGENT_NOISE)}")
        self.agent_noise = agent_noise
        self.envs = list(envs)
        # env i plays episodes[i] in order (``env.reset(**reset_kwargs(episode))``), cycling; None:
        # the env picks its own episodes
        self.schedule = None if episodes is None else [list(e) for e in episodes]
        if self.schedule is not None and (len(self.schedule) != len(self.envs) or not all(self.schedule)):
            raise ValueError("episodes needs one non-empty episode list per env")
        self._reset_kwargs = reset_kwargs or (lambda e: {"options": {"episode": e}})
        self._cursor = [0] * len(self.envs)
        self.metric_keys = tuple(metric_keys)
        _check_actions(self.envs[0], agent)
        self.num_envs = len(self.envs)
        self.agent = agent.eval()
        self.expert = expert
        self.rewards = rewards
        self.loop = loop
        self.success_predictor = success_predictor
        self.fixed_reward_config = fixed_reward_config
        self.log_by_config = log_by_config
        self.num_configs = len(rewards.fail_costs)
        if fixed_reward_config is not None and not 0 <= fixed_reward_config < self.num_configs:
            raise ValueError(f"reward config {fixed_reward_config} out of range 0..{self.num_configs - 1}")
        self._obs_to_tensor = obs_to_tensor or _default_obs_to_tensor
        self.horizon = loop.horizon  # else read from the env after its first reset
        self.single_observation_space = policy_observation_space(agent, self.num_configs, loop,
                                                                 success_predictor is not None)
        self.single_action_space = spaces.Discrete(2)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._rng = np.random.default_rng(0)
        self._torch_gen = torch.Generator().manual_seed(0)
        self._noise_seed = 0
        self._episode_gens = [torch.Generator() for _ in self.envs]  # agent_noise="episode"

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._torch_gen = torch.Generator().manual_seed(seed)
            self._noise_seed = seed
        task_obs = []
        self._cursor = [0] * self.num_envs
        for i, env in enumerate(self.envs):
            o, _ = env.reset(**{"seed": None if seed is None else seed + i, **self._next_episode(i)})
            task_obs.append(o)
        if self.loop.progress_obs and self.horizon is None:
            self.horizon = _env_horizon(self.envs[0])
        b = self.num_envs
        self.agent_state = self.agent.initial_state(b)
        self.pred_state = self.success_predictor.initial_state(b) if self.success_predictor is not None else None
        self.prev_ask = np.zeros(b, dtype=np.int64)
        self.expert_acted = np.zeros(b, dtype=np.int64)
        self.reward_config = np.array([self._draw_config() for _ in range(b)], dtype=np.int64)
        self.who = [[] for _ in range(b)]  # per env, per step: True where the expert acted
        self.expert_steps = np.zeros(b, dtype=np.int64)  # = sum(who[i]), kept to avoid rescans
        self.task_return = np.zeros(b, dtype=np.float64)  # the task env's summed reward, this episode
        self._read_observations(task_obs, np.ones(b, dtype=bool))
        return self._observation(), {}

    def step(self, ask):
        ask = np.asarray(ask, dtype=np.int64).reshape(self.num_envs)
        if not np.isin(ask, (AGENT, EXPERT)).all():
            raise ValueError(f"help decisions must be 0 (agent) or 1 (expert), got {ask.tolist()}")
        want = ask == EXPERT
        if self.loop.budget is not None:
            expert_acts = want & (self.expert_steps < self.loop.budget)
        else:
            expert_acts = want
        first = expert_acts & (self.expert_steps == 0)
        self.expert_steps += expert_acts
        actions = self.agent_action.copy()
        for i in np.flatnonzero(expert_acts):  # the expert is queried only where it acts
            actions[i] = self.expert.act(self.envs[i])

        task_obs, done = [], np.zeros(self.num_envs, dtype=bool)
        succeeded = np.zeros(self.num_envs, dtype=bool)
        task_reward = np.zeros(self.num_envs, dtype=np.float64)  # the task env's own reward of this step
        finished: dict[int, dict[str, float]] = {}
        dense = self.rewards.task_reward_weight != 0.0
        for i, env in enumerate(self.envs):
            self.who[i].append(bool(expert_acts[i]))
            o, r, term, trunc, info = env.step(int(actions[i]))
            task_reward[i] = float(r)
            self.task_return[i] += task_reward[i]
            cut = not (term or trunc) and self.loop.step_limit is not None and len(self.who[i]) >= self.loop.step_limit
            if term or trunc or cut:
                # a cut by the step limit (the M x N heuristic) is a failure, whatever the env says
                if cut and _env_method(env, "episode_metrics") is not None:
                    # the env reports its metrics only when it ends an episode itself: ask it for them
                    info = {**info, "episode_metrics": _env_method(env, "episode_metrics")()}
                metrics = episode_metrics(info, len(self.who[i]), self.metric_keys, failed=cut)
                metrics.update(episode_help_metrics(self.who[i]))
                metrics["interruptions"] = metrics["help_requests"]
                metrics["handback_success"] = float(metrics["success"] == 1.0 and metrics["asked_at_all"] == 1.0
                                                    and not self.who[i][-1])
                metrics["reward_config"] = float(self.reward_config[i])
                if dense:  # the episode's summed task term, for its exact return (mean_episode_return)
                    metrics["task_return"] = float(self.task_return[i])
                finished[i] = metrics
                done[i], succeeded[i] = True, metrics["success"] == 1.0
                o, _ = env.reset(**self._next_episode(i))
            task_obs.append(o)

        reward = ask_rewards(self.rewards, self.reward_config, expert_acts, first, done & ~succeeded, succeeded,
                             task_reward)
        self.prev_ask = np.where(done, 0, ask)
        self.expert_acted = np.where(done, 0, expert_acts.astype(np.int64))
        self.expert_steps[done] = 0
        self.task_return[done] = 0.0
        self.finished_who = {int(i): self.who[i] for i in np.flatnonzero(done)}  # who acted, per finished episode
        for i in np.flatnonzero(done):
            self.who[i] = []
            self.reward_config[i] = self._draw_config()
        self._read_observations(task_obs, done)
        infos = self._infos(finished)
        return self._observation(), reward.astype(np.float64), done, np.zeros(self.num_envs, dtype=bool), infos

    @property
    def episode_steps(self) -> np.ndarray:
        """(B,): steps already taken in each env's current episode."""
        return np.array([len(w) for w in self.who], dtype=np.int64)

    # ------------------------------------------------------------------ internals
    def _next_episode(self, i: int) -> dict:
        """The reset kwargs of env i's next scheduled episode ({} when it picks its own); with
        per-episode agent noise, env i's generator is seeded for that episode."""
        if self.agent_noise == "episode":  # episode index i + c * num_envs: its place in episodes[i::num_envs]
            index = i + self._cursor[i] * self.num_envs
            self._episode_gens[i].manual_seed(episode_noise_seed(self._noise_seed, index))
        if self.schedule is None:
            if self.agent_noise == "episode":
                self._cursor[i] += 1
            return {}
        episodes = self.schedule[i]
        kwargs = self._reset_kwargs(episodes[self._cursor[i] % len(episodes)])
        self._cursor[i] += 1
        return kwargs

    def _draw_config(self) -> int:
        if self.fixed_reward_config is not None:
            return self.fixed_reward_config
        return int(self._rng.integers(self.num_configs))

    @torch.no_grad()
    def _read_observations(self, task_obs: list[dict], episode_start: np.ndarray) -> None:
        """One batched agent forward over the new observations: logits, beliefs, its action."""
        if isinstance(task_obs[0], dict):
            batch = {k: np.stack([o[k] for o in task_obs]) for k in task_obs[0]}
        else:  # a plain (Box) observation reaches the agent as {"obs": ...}
            batch = {"obs": np.stack(task_obs)}
        self.task_obs = batch
        start = torch.as_tensor(episode_start)
        out = self.agent.step(self._obs_to_tensor(batch), self.agent_state, start)
        self.agent_state = out.state
        self.agent_logits = out.logits
        self.beliefs = out.beliefs
        if self.loop.agent_argmax:
            action = out.logits.argmax(-1)
        elif self.agent_noise == "episode":  # each env's row from its episode's own generator
            probs = torch.softmax(out.logits.double(), -1)
            action = torch.cat([torch.multinomial(probs[i:i + 1], 1, generator=g).squeeze(-1)
                                for i, g in enumerate(self._episode_gens)])
        else:
            probs = torch.softmax(out.logits.double(), -1)
            action = torch.multinomial(probs, 1, generator=self._torch_gen).squeeze(-1)
        self.agent_action = action.numpy().astype(np.int64)
        if self.success_predictor is not None:
            prob, self.pred_state = self.success_predictor.step(out.beliefs, self.pred_state, start)
            self.success_prob = prob.reshape(-1, 1).float().numpy()

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {
            "beliefs": self.beliefs.float().numpy().copy(),
            "prev_ask": self.prev_ask.copy(),
            "expert_acted": self.expert_acted.copy(),
            "reward_config": self.reward_config.copy(),
        }
        if self.success_predictor is not None:
            obs["success_prob"] = self.success_prob.copy()
        if self.loop.action_obs:
            obs["agent_action"] = self.agent_action.copy()
        if self.loop.progress_obs:
            steps = self.episode_steps.astype(np.float32)
            obs["elapsed"] = np.minimum(steps / self.horizon, 1.0).reshape(-1, 1)
            if self.loop.budget is not None:
                left = np.maximum(self.loop.budget - self.expert_steps, 0) / max(self.loop.budget, 1)
                obs["budget_left"] = left.astype(np.float32).reshape(-1, 1)
        return obs

    def _infos(self, finished: dict[int, dict[str, float]]) -> dict:
        if not finished:
            return {}
        b = self.num_envs
        block: dict[str, np.ndarray] = {}
        for i, metrics in finished.items():
            items = dict(metrics)
            if self.log_by_config:
                c = int(metrics["reward_config"])
                for k in ("success", "expert_proportion"):
                    items[f"config_{c:02d}/{k}"] = metrics[k]
            for k, v in items.items():
                if k not in block:
                    block[k] = np.zeros(b, dtype=np.float64)
                    block["_" + k] = np.zeros(b, dtype=bool)
                block[k][i] = v
                block["_" + k][i] = True
        mask = np.zeros(b, dtype=bool)
        mask[list(finished)] = True
        return {"episode_metrics": block, "_episode_metrics": mask}

    # ------------------------------------------------------------------ exact resume
    @property
    def can_save_state(self) -> bool:
        """Whether every task env offers ``get_state()`` / ``set_state()`` (through wrappers)."""
        return all(_env_method(e, "get_state") and _env_method(e, "set_state") for e in self.envs)

    def get_state(self) -> list:
        if not self.can_save_state:
            raise Ask4HelpError("the task's envs have no get_state()/set_state(): this loop cannot be saved")
        return [
            {
                "envs": [_env_method(e, "get_state")() for e in self.envs],
                "cursors": list(self._cursor),
                "horizon": self.horizon,
                "agent_state": self.agent_state.tolist(),
                "pred_state": None if self.pred_state is None else self.pred_state.tolist(),
                "agent_action": self.agent_action.tolist(),
                "agent_logits": self.agent_logits.tolist(),
                "beliefs": self.beliefs.tolist(),
                "task_obs": {k: v.tolist() for k, v in self.task_obs.items()},
                "success_prob": None if self.success_predictor is None else self.success_prob.tolist(),
                "prev_ask": self.prev_ask.tolist(),
                "expert_acted": self.expert_acted.tolist(),
                "reward_config": self.reward_config.tolist(),
                "who": self.who,
                "task_return": self.task_return.tolist(),
                "rng": self._rng.bit_generator.state,
                "torch_gen": self._torch_gen.get_state().tolist(),
            }
        ]

    def set_state(self, states: list) -> None:
        (s,) = states
        for env, es in zip(self.envs, s["envs"], strict=True):
            _env_method(env, "set_state")(es)
        self._cursor = list(s.get("cursors", self._cursor))
        self.horizon = s.get("horizon", self.horizon)
        self.agent_state = torch.tensor(s["agent_state"], dtype=torch.float32)
        self.pred_state = None if s["pred_state"] is None else torch.tensor(s["pred_state"], dtype=torch.float32)
        self.prev_ask = np.array(s["prev_ask"], dtype=np.int64)
        self.expert_acted = np.array(s["expert_acted"], dtype=np.int64)
        self.reward_config = np.array(s["reward_config"], dtype=np.int64)
        self.who = [list(w) for w in s["who"]]
        self.expert_steps = np.array([sum(w) for w in self.who], dtype=np.int64)
        self.task_return = np.array(s.get("task_return", [0.0] * len(self.who)), dtype=np.float64)
        self._rng.bit_generator.state = s["rng"]
        self._torch_gen.set_state(torch.tensor(s["torch_gen"], dtype=torch.uint8))
        self.agent_action = np.array(s["agent_action"], dtype=np.int64)
        self.agent_logits = torch.tensor(s["agent_logits"], dtype=torch.float32)
        self.beliefs = torch.tensor(s["beliefs"], dtype=torch.float32)
        if s["success_prob"] is not None:
            self.success_prob = np.array(s["success_prob"], dtype=np.float32)
        space = self.envs[0].observation_space
        dtype = (lambda k: space[k].dtype) if isinstance(space, spaces.Dict) else (lambda k: space.dtype)
        self.task_obs = {k: np.array(v, dtype=dtype(k)) for k, v in s["task_obs"].items()}

    def close_extras(self, **kwargs):
        for env in self.envs:
            env.close()


def policy_observation_space(agent: FrozenAgent, num_configs: int, loop: HelpLoopConfig,
                             success_prob: bool) -> spaces.Dict:
    """What the Ask4Help policy reads at each step, for any help loop: the agent's beliefs, the last
    ask, whether the expert acted, the reward configuration, and the optional inputs the loop
    config turns on (success probability, the agent's proposed action, elapsed time, budget left)."""
    obs = {
        "beliefs": spaces.Box(-np.inf, np.inf, (agent.belief_size,), np.float32),
        "prev_ask": spaces.Discrete(2),
        "expert_acted": spaces.Discrete(2),
        "reward_config": spaces.Discrete(num_configs),
    }
    if success_prob:
        obs["success_prob"] = spaces.Box(0.0, 1.0, (1,), np.float32)
    if loop.action_obs:
        obs["agent_action"] = spaces.Discrete(agent.num_actions)
    if loop.progress_obs:
        obs["elapsed"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        if loop.budget is not None:
            obs["budget_left"] = spaces.Box(0.0, 1.0, (1,), np.float32)
    return spaces.Dict(obs)


def _env_method(env: gym.Env, name: str):
    """``env``'s method ``name``, found through gymnasium wrappers (None when it has none)."""
    try:
        fn = env.get_wrapper_attr(name)
    except AttributeError:
        return None
    return fn if callable(fn) else None


def _check_actions(env: gym.Env, agent: FrozenAgent) -> None:
    space = env.action_space
    if not isinstance(space, spaces.Discrete):
        raise Ask4HelpError(f"the help loop needs a Discrete action space, the task env has {space}")
    if int(space.n) != int(agent.num_actions):
        raise Ask4HelpError(f"the agent has {agent.num_actions} actions, the task env {int(space.n)}: "
                            "they must be the same action set")


def _env_horizon(env: gym.Env) -> int:
    """The episode step limit of a task env: MiniGrid's ``max_steps`` or the registered
    ``max_episode_steps``."""
    steps = getattr(env.unwrapped, "max_steps", None) or (env.spec.max_episode_steps if env.spec else None)
    if not steps:
        raise ValueError("the help loop's elapsed-time input needs the episode step limit: the env has no "
                         "max_steps or spec.max_episode_steps; set HelpLoopConfig.horizon (or progress_obs=False)")
    return int(steps)


def _default_obs_to_tensor(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Every observation key as a tensor; a key that is not numeric (a text mission, say) needs the
    task's own ``obs_to_tensor``."""
    out = {}
    for k, v in batch.items():
        try:
            out[k] = torch.as_tensor(v)
        except (TypeError, ValueError, RuntimeError):
            raise Ask4HelpError(f"observation {k!r} ({np.asarray(v).dtype}) cannot become a tensor: give the "
                                "Task an obs_to_tensor that turns it into numbers") from None
    return out

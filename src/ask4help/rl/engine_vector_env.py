"""A task's batched engine as a gymnasium vector env, for training the task's own agent on it.

:class:`EngineVectorEnv` is what ``gymnasium.vector.SyncVectorEnv`` over the task's per-env envs
(SAME_STEP autoreset) gives the PPO trainer: the same observations, rewards, terminations and
truncations, the final observation of every truncated episode in ``infos["final_obs"]`` (so PPO
bootstraps it from V(final observation)), and the episode metrics (``success``, ``spl``,
``episode_length``, ``dist_to_target`` and the task's own) in ``infos["episode_metrics"]`` where
an episode ends. With the engine drawing its episodes from the split as the envs do
(``BatchedObjectNav.drawn``: env i's generator seeded with ``seed + i``, as ``SyncVectorEnv``
seeds its envs) an agent trained on it gets the very weights it gets on the per-env envs
(``tests/test_engine_vector_env.py``). ``get_state`` / ``set_state`` are the engine's, for exact
resume. Gymnasium has no vector env over arrays of env state, so this adapter is ours.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ask4help.rl.batched_engine import BatchedEngine

EPISODE_KEYS = ("success", "spl", "episode_length", "dist_to_target")


class EngineVectorEnv(gym.vector.VectorEnv):
    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, engine: BatchedEngine, single_observation_space: gym.Space, single_action_space: gym.Space):
        self.engine = engine
        self.num_envs = int(engine.num_envs)
        self.single_observation_space = single_observation_space
        self.single_action_space = single_action_space
        self.observation_space = gym.vector.utils.batch_space(single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(single_action_space, self.num_envs)
        self._keys = (*EPISODE_KEYS, *tuple(getattr(engine, "metric_keys", ())))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._typed(self.engine.reset(seed=seed)), {}

    def step(self, actions):
        out = self.engine.step(np.asarray(actions, dtype=np.int64).reshape(self.num_envs))
        done = out.terminated | out.truncated
        infos: dict = {}
        if done.any():
            values = {
                "success": out.success,
                "spl": out.spl,
                "episode_length": out.episode_length,
                "dist_to_target": out.dist_to_target,
                **out.metrics,
            }
            block: dict[str, np.ndarray] = {}
            for k in self._keys:
                block[k] = np.where(done, np.asarray(values[k], dtype=np.float64), 0.0)
                block["_" + k] = done.copy()
            infos = {"episode_metrics": block, "_episode_metrics": done.copy()}
            if out.truncated.any():
                final = self._typed(out.final_obs)
                rows = np.empty(self.num_envs, dtype=object)
                for i in np.flatnonzero(done):
                    rows[i] = {k: v[i] for k, v in final.items()}
                infos["final_obs"] = rows
                infos["_final_obs"] = done.copy()
        return (
            self._typed(out.obs),
            np.asarray(out.reward, dtype=np.float64),
            out.terminated.copy(),
            out.truncated.copy(),
            infos,
        )

    def _typed(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observations in the dtypes of the observation space (as ``SyncVectorEnv`` batches them)."""
        space = self.observation_space
        if isinstance(space, gym.spaces.Dict):
            return {k: np.asarray(obs[k], dtype=space[k].dtype) for k in space.keys()}
        return obs

    # exact resume: the engine's whole batch (the trainer's AutoresetAdapter finds these)
    def get_state(self) -> list:
        return [self.engine.get_state()]

    def set_state(self, states: list) -> None:
        (state,) = states
        self.engine.set_state(state)


__all__ = ["EngineVectorEnv"]

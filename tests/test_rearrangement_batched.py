"""The batched rearrangement engine is exactly RearrangementEnv, step for step, on every val and test
scene: observations, rewards, terminations, truncations, episode metrics (fixed_strict, misplaced,
energy, success) and the expert's actions, over random action sequences with autoreset; drawn
training episodes too; its state round-trips through JSON, the expert's memory included."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ask4help.config import RearrangementConfig
from ask4help.envs.rearrangement import visibility
from ask4help.envs.rearrangement.batched import BatchedRearrangement
from ask4help.envs.rearrangement.env import RearrangementEnv
from ask4help.envs.rearrangement.episodes import load_episodes
from ask4help.envs.rearrangement.expert import RearrangementExpert, pose_bfs, pose_bfs_fast, pose_search
from ask4help.errors import Ask4HelpError

KEYS = ("success", "fixed_strict", "misplaced", "energy", "episode_length")


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


class _Reference:
    """N RearrangementEnvs playing a schedule (or drawing), one expert, as the help loop runs them."""

    def __init__(self, split, cfg, schedule=None, num_envs=None):
        self.schedule = schedule
        n = len(schedule) if schedule is not None else num_envs
        self.envs = [RearrangementEnv(split, cfg) for _ in range(n)]
        self.cursor = [0] * n
        self.expert = RearrangementExpert()

    def reset(self, i, seed=None):
        if self.schedule is None:
            obs, _ = self.envs[i].reset(seed=seed)
            return obs
        row = self.schedule[i]
        obs, _ = self.envs[i].reset(options={"episode": row[self.cursor[i] % len(row)]})
        self.cursor[i] += 1
        return obs


def _check(
    batch: BatchedRearrangement,
    ref: _Reference,
    steps: int,
    seed: int,
    expert_p: float,
    ask_p=1.0,
    seed_reset: int | None = None,
    p_done: float = 0.02,
    prepare=None,
) -> tuple[int, int]:
    """Step both with the same actions (the expert's where it is asked and acts, else random);
    assert everything equal. Returns (episodes ended, of which truncated). ``prepare(batch, ref)``
    may set both to other states after the reset."""
    n = batch.num_envs
    rng = np.random.default_rng(seed)
    ref_obs = [ref.reset(i, None if seed_reset is None else seed_reset + i) for i in range(n)]
    obs = batch.reset(seed=seed_reset)
    if prepare is not None:
        prepare(batch, ref)
        ref_obs, obs = [e._obs() for e in ref.envs], batch.observations()
    ended = truncated = 0
    for t in range(steps):
        for i in range(n):
            for k in ("image", "goal_image"):
                assert np.array_equal(obs[k][i], ref_obs[i][k]), (t, i, k)
            assert obs["direction"][i] == ref_obs[i]["direction"] and obs["held"][i] == ref_obs[i]["held"], (t, i)
        assert obs["image"].dtype == np.uint8 and obs["direction"].dtype == obs["held"].dtype == np.int64
        asked = rng.random(n) < ask_p
        expert = batch.expert_actions(asked)
        assert expert[asked].tolist() == [ref.expert.act(ref.envs[i]) for i in np.flatnonzero(asked)], t
        follow = asked & (rng.random(n) < expert_p)
        # random actions with a rare Done, so episodes also run to the step limit
        p = np.array([0.2, 0.2, 0.3, 0.1, 0.1, 0.1, 0.0])
        p[:6] *= (1 - p_done) / p[:6].sum()
        p[6] = p_done
        actions = np.where(follow, expert, rng.choice(7, n, p=p))
        out = batch.step(actions)
        obs = out.obs
        for i, env in enumerate(ref.envs):
            o, r, term, trunc, info = env.step(int(actions[i]))
            assert out.reward[i] == r and out.terminated[i] == term and out.truncated[i] == trunc, (t, i)
            m = info["episode_metrics"] if term or trunc else env.episode_metrics()  # a cut reads them too
            got = {
                "success": out.success[i],
                "episode_length": out.episode_length[i],
                **{k: v[i] for k, v in out.metrics.items()},
            }
            if term or trunc:
                assert all(_same(got[k], m[k]) for k in KEYS), (t, i, got, m)
                assert math.isnan(out.spl[i]) and math.isnan(out.dist_to_target[i])
                o = ref.reset(i)
                ended += 1
                truncated += bool(trunc)
            else:
                assert all(_same(got[k], m[k]) for k in KEYS if k != "success"), (t, i, got, m)
            ref_obs[i] = o
    return ended, truncated


@pytest.mark.parametrize("split", ["val", "test"])
def test_every_scene_step_for_step(split):
    """30 envs, two per scene (episodes 0-9 and 10-19 of each scene, in order), 70 steps: every
    val / test scene, the expert asked at random and mostly followed where asked."""
    cfg = RearrangementConfig()
    episodes = load_episodes(split, cfg)
    num_envs = 30
    schedule = [episodes[(i // 2) * 20 + (i % 2) * 10 :][:10] for i in range(num_envs)]
    assert len({row[0].scene_id for row in schedule}) == 15
    ended, _ = _check(
        BatchedRearrangement(schedule, cfg), _Reference(split, cfg, schedule), 70, seed=1, expert_p=0.8, ask_p=0.5
    )
    assert ended > 20


def test_long_sequences_to_the_step_limit():
    """Five val scenes over 450 steps: episodes end by Done (the expert's, right or wrong, and
    rare random ones) and by the 200-step limit; objects are picked up, dropped and toggled."""
    cfg = RearrangementConfig()
    episodes = load_episodes("val", cfg)
    schedule = [episodes[i * 20 + 10 : i * 20 + 20] for i in (0, 3, 7, 11, 14)]
    ended, truncated = _check(
        BatchedRearrangement(schedule, cfg),
        _Reference("val", cfg, schedule),
        450,
        seed=2,
        expert_p=0.9,
        ask_p=np.array([1.0, 1.0, 0.3, 0.05, 0.0]),
        p_done=0.002,
    )
    assert ended > 10 and truncated >= 3


def _blocked_goal_states(batch: BatchedRearrangement, ref: _Reference) -> None:
    """In every env: a moved object j held, another object standing on j's goal cell, so the expert
    must give j up for now and park it (and, later, fail again or come back to it). Set through
    both ``set_state`` (the batch's from the env's)."""
    state = batch.get_state()
    for i, env in enumerate(ref.envs):
        s = env.get_state()
        e = env.episode
        j = next(
            j
            for j in range(len(e.goal_cells))
            if e.start_cells[j] != e.goal_cells[j] and tuple(s["pose"][:2]) != e.goal_cells[j]
        )
        k = (j + 1) % len(e.goal_cells)
        cells = [list(c) for c in s["cells"]]
        cells[j], cells[k] = [-1, -1], list(e.goal_cells[j])
        s.update(cells=cells, held=j)
        env.set_state(s)
        for key, value in (("cells", cells), ("held", j), ("steps", s["step_count"])):
            state[key][i] = value
    batch.set_state(state)


def test_expert_parks_and_gives_up_step_for_step():
    """The expert's failure and parking path (a held object whose goal cell is taken), one episode
    of every val scene, the expert in charge: its memory (failures, parking, target) agrees."""
    from ask4help.envs.rearrangement.expert import RearrangementExpert

    cfg = RearrangementConfig()
    episodes = load_episodes("val", cfg)
    schedule = [[episodes[i * 20 + 19]] for i in range(15)]
    parks = []
    original = RearrangementExpert._park
    RearrangementExpert._park = lambda self, *a: parks.append(1) or original(self, *a)
    try:
        ref = _Reference("val", cfg, schedule)
        _check(BatchedRearrangement(schedule, cfg), ref, 40, seed=5, expert_p=1.0, prepare=_blocked_goal_states)
    finally:
        RearrangementExpert._park = original
    assert len(parks) > 2 * 15  # both sides parked in every env


def test_drawn_training_episodes_tiny():
    """rearrangement-tiny's train-ask, each env drawing its episodes from its seeded generator."""
    cfg = RearrangementConfig.tiny()
    ended, truncated = _check(
        BatchedRearrangement.drawn("train-ask", 8, cfg),
        _Reference("train-ask", cfg, None, 8),
        300,
        seed=3,
        expert_p=0.6,
        ask_p=0.7,
        seed_reset=5,
    )
    assert ended > 30 and truncated >= 1


def test_the_layered_search_is_the_reference_search():
    """pose_bfs_fast gives pose_bfs's distances and first actions, and pose_search (the expert's:
    kept per state) gives them too, the same read-only arrays when a state comes again."""
    rng = np.random.default_rng(0)
    for s in (6, 9, 11):
        for _ in range(60):
            walk = np.zeros((s, s), dtype=bool)
            walk[1:-1, 1:-1] = rng.random((s - 2, s - 2)) < 0.7
            walk[1, 1] = True
            c = np.argwhere(walk)
            x, y = (int(v) for v in c[rng.integers(len(c))])
            d = int(rng.integers(4))
            fd, ff = pose_bfs_fast(walk, x, y, d)
            rd, rf = pose_bfs(walk, x, y, d)
            assert np.array_equal(fd, rd) and np.array_equal(ff, rf), (s, x, y, d)
            kept = pose_search(walk.copy(), x, y, d)
            assert np.array_equal(kept[0], rd) and np.array_equal(kept[1], rf) and not kept[0].flags.writeable
            assert all(a is b for a, b in zip(pose_search(walk.copy(), x, y, d), kept))


@pytest.mark.parametrize("v", [3, 7, 11])
def test_batched_occlusion_is_minigrids(v):
    """process_vis (a table per view row; cell by cell above 9 x 9) against MiniGrid's own."""
    from minigrid.core.grid import Grid
    from minigrid.core.world_object import Wall

    rng = np.random.default_rng(v)
    see = rng.random((300, v, v)) < 0.6
    got = visibility.process_vis(see)
    for k in range(len(see)):
        grid = Grid(v, v)
        for i, j in np.argwhere(~see[k]):
            grid.set(int(i), int(j), Wall())
        assert np.array_equal(grid.process_vis((v // 2, v - 1)), got[k]), k


def test_state_round_trips_through_json():
    cfg = RearrangementConfig.tiny()

    def run(engine, steps, rng):
        outs = []
        for _ in range(steps):
            ask = rng.random(engine.num_envs) < 0.6
            ex = engine.expert_actions(ask)
            out = engine.step(np.where(ask, ex, rng.integers(0, 6, engine.num_envs)))
            outs.append((out, ex))
        return outs

    a = BatchedRearrangement.drawn("train-ask", 5, cfg)
    a.reset(seed=1)
    run(a, 45, np.random.default_rng(0))
    b = BatchedRearrangement.drawn("train-ask", 5, cfg)
    b.reset(seed=77)
    b.set_state(json.loads(json.dumps(a.get_state())))
    for (oa, ea), (ob, eb) in zip(run(a, 150, np.random.default_rng(9)), run(b, 150, np.random.default_rng(9))):
        assert np.array_equal(ea, eb) and np.array_equal(oa.reward, ob.reward)
        assert np.array_equal(oa.terminated, ob.terminated) and np.array_equal(oa.truncated, ob.truncated)
        assert all(np.array_equal(oa.obs[k], ob.obs[k]) for k in oa.obs)
        assert all(np.array_equal(oa.metrics[k], ob.metrics[k]) for k in oa.metrics)


def test_bad_actions_and_schedules_are_refused():
    batch = BatchedRearrangement([load_episodes("val")[:2]] * 2)
    batch.reset()
    with pytest.raises(Ask4HelpError, match="0..6"):
        batch.step(np.array([0, 7]))
    with pytest.raises(Ask4HelpError, match="episode list per env"):
        BatchedRearrangement([[], []])

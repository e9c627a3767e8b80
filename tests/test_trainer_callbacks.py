"""``PPOTrainer.train``'s side concerns as callbacks (``ask4help.rl.callbacks``): the hooks' order and
what the trainer's state holds at each, an overlapped pipeline drained only for the callback that asks,
``close`` however ``train`` ends; and ``trainer.state`` as the one value a checkpoint holds."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ask4help.rl.callbacks import TrainerCallback  # noqa: E402
from ask4help.rl.ppo import PPOConfig, PPOTrainer  # noqa: E402
from ask4help.rl.state import RolloutState, TrainerState  # noqa: E402
from ask4help.rl.torch_helpers import seed_everything  # noqa: E402

from toy_envs import MemoryEnv, TinyGRUPolicy, make_vec  # noqa: E402

FRAMES = 4 * 8  # one update: 4 envs x 8 steps


def _trainer(out_dir=None, **over) -> PPOTrainer:
    kw = dict(
        total_steps=3 * FRAMES, num_envs=4, num_steps=8, num_minibatches=2, log_every=0, checkpoint_every=0, seed=5
    )
    cfg = PPOConfig(**{**kw, **over})
    seed_everything(5)
    envs = make_vec(lambda: MemoryEnv(num_cues=3, min_len=2, max_len=5), cfg.num_envs)
    return PPOTrainer(
        TinyGRUPolicy({"cue": 4, "last": 2}, 3),
        envs,
        cfg,
        out_dir=out_dir,
        run_metadata={"kind": "agent", "task": "toy-memory"},
    )


class Recorder(TrainerCallback):
    def __init__(self, want_at: int | None = None, fail_at: int | None = None):
        self.events: list[tuple] = []
        self.want_at, self.fail_at = want_at, fail_at

    def on_training_start(self, num_updates):
        self.events.append(("start", num_updates, self.trainer.update))

    def wants_state(self):
        return self.trainer.update + 1 == self.want_at

    def on_metrics(self, stats):
        if self.trainer.update == self.fail_at:
            raise RuntimeError("the callback failed")
        self.events.append(("metrics", self.trainer.update, "perf/fps" in stats, "global_step" in stats))

    def on_update_end(self):
        tr = self.trainer
        proc = tr._rollout_process
        self.events.append(
            (
                "end",
                tr.update,
                tr.state.last_stats["global_step"] == tr.global_step,
                None if proc is None else proc.in_flight,
            )
        )

    def on_training_end(self):
        self.events.append(("training_end", self.trainer.update))

    def close(self):
        self.events.append(("close",))


def test_hooks_run_in_order_after_the_trainers_own(tmp_path):
    tr, rec = _trainer(out_dir=tmp_path / "run"), Recorder()
    stats = tr.train(progress=False, callbacks=[rec])
    per_update = [e for u in (1, 2, 3) for e in (("metrics", u, True, False), ("end", u, True, None))]
    assert rec.events == [("start", 3, 0), *per_update, ("training_end", 3), ("close",)]
    assert stats["update"] == 3 and stats["global_step"] == 3 * FRAMES
    assert (tmp_path / "run" / "config.json").is_file() and (tmp_path / "run" / "model.safetensors").is_file()
    assert [d.name for d in (tmp_path / "run" / "checkpoints").iterdir()] == [f"step_{3 * FRAMES:012d}"]
    tr.close()


def test_overlap_drains_only_for_the_update_a_callback_wants():
    tr, rec = _trainer(overlap=True, total_steps=4 * FRAMES), Recorder(want_at=2)
    tr.train(progress=False, callbacks=[rec])
    in_flight = {e[1]: e[3] for e in rec.events if e[0] == "end"}
    assert in_flight == {1: True, 2: False, 3: True, 4: False}  # 4: the end of train() drains
    tr.sync_rollout()  # nothing in flight after train(): the state is the trainer's again
    tr.close()


def test_close_runs_and_the_rollout_process_stops_when_a_callback_fails():
    tr, rec = _trainer(overlap=True), Recorder(fail_at=2)
    with pytest.raises(RuntimeError, match="the callback failed"):
        tr.train(progress=False, callbacks=[rec])
    assert rec.events[-1] == ("close",) and tr._rollout_process is None
    assert tr.update == 2
    tr.close()


def test_the_trainer_state_is_one_value():
    tr = _trainer()
    st = tr.state
    assert isinstance(st, TrainerState) and isinstance(st.rollout, RolloutState)
    assert st.update_generator is st.rollout.generator and not st.own_update_generator
    tr.train(progress=False, until_update=1)
    assert (tr.update, tr.global_step) == (st.update, st.rollout.global_step) == (1, FRAMES)
    assert st.last_stats["update"] == 1 and st.window.episodes > 0
    tr.close()
    assert _trainer(overlap=True).state.own_update_generator

"""``train --eval-every`` / ``--stop-on-plateau`` (``ask4help.evaluation.eval_callback``): the help
each method needs at a success level, interpolated along its frontier; the callback measuring and
logging while a tiny run trains, the best policy kept and loadable, a plateau ending the run,
evaluations that leave the training unchanged, exact resume, and bad values refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ask4help.checkpoint import load_checkpoint, read_checkpoint_meta
from ask4help.config import TrainingEvalConfig
from ask4help.evaluation import training_eval as te

from toy_envs import killed_copy, same_weights

TINY = "objectnav-tiny"
EVERY = 256  # frames: one update of 4 envs x 64 steps
RUN = ("--task", TINY, "--steps", "1024", "--envs", "4", "--checkpoint-every", "256", "--no-progress")
EVAL = ("--eval-every", str(EVERY), "--eval-episodes", "8")


def _row(success: float, help_: float, family: str = te.OURS) -> dict:
    return {"method": "x", "param": None, "family": family, "success": success, "expert_proportion": help_}


def test_help_is_interpolated_along_the_frontier_and_not_reached_is_none():
    rows = [_row(0.7, 0.1), _row(0.9, 0.3), _row(0.8, 0.5)]  # (0.8, 0.5) is beaten: off the frontier
    assert te.help_at(rows, 0.8) == pytest.approx(0.2)  # halfway from (0.1, 70%) to (0.3, 90%)
    assert te.help_at(rows, 0.9) == pytest.approx(0.3)
    assert te.help_at(rows, 0.6) == pytest.approx(0.1)  # below the cheapest point: that point
    assert te.help_at(rows, 0.6, anchor=_row(0.5, 0.0, "agent alone")) == pytest.approx(0.05)
    assert te.help_at(rows, 0.95) is None
    cfg = TrainingEvalConfig(levels=(0.8, 0.95), metric_level=0.9)
    assert te.score(rows, cfg) == pytest.approx(0.3)
    assert te.score(rows, TrainingEvalConfig(metric_level=0.95)) == pytest.approx(1.05)  # 1 + shortfall
    baselines = {
        "rows": [_row(0.75, 0.2, "Naive Helper"), _row(0.85, 0.4, "Naive Helper"), _row(0.9, 0.25, "M x N")],
        "oracle": [_row(0.7, 0.0, "oracle"), _row(1.0, 0.1, "oracle")],
    }
    low, high = te.summarise(rows, baselines, cfg)
    assert low["help"] == {
        te.OURS: pytest.approx(0.2),
        "Naive Helper": pytest.approx(0.3),
        "M x N": pytest.approx(0.25),
        "oracle": pytest.approx(1 / 30),
    }
    assert low["best_baseline"] == "M x N" and low["ratio_to_oracle"] == pytest.approx(6.0)
    assert high["help"][te.OURS] is None and high["ratio_to_oracle"] is None and high["best_baseline"] is None
    line = te.summary_line(512, [low, high], {"score": 0.3, "frame": 256})
    assert "\n" not in line and "not reached" in line and "6.00x" in line and "512 frames" in line


def test_configurations_are_spread_over_the_policys():
    assert te.chosen_configs(30, 8) == [0, 4, 8, 12, 17, 21, 25, 29]
    assert te.chosen_configs(30, 0) == list(range(30)) == te.chosen_configs(30, 40)


def _error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize(
    "args, needles",
    [
        (("--eval-every", "-1"), ["--eval-every"]),
        (("--eval-every", "256", "--eval-episodes", "0"), ["--eval-episodes"]),
        (("--eval-every", "256", "--stop-on-plateau", "0"), ["--stop-on-plateau"]),
        (("--stop-on-plateau", "3"), ["--stop-on-plateau", "--eval-every"]),
        (("--eval-episodes", "8"), ["--eval-episodes", "--eval-every"]),
        (("--eval-every", "256", "--plateau-min-delta", "0.01"), ["--plateau-min-delta", "--stop-on-plateau"]),
        (("--eval-every", "256", "--stop-on-plateau", "2", "--plateau-min-delta", "nan"), ["finite", "nan"]),
        (("--eval-every", "256", "--stop-on-plateau", "2", "--plateau-min-delta", "-0.1"), [">= 0", "-0.1"]),
    ],
)
def test_bad_evaluation_flags_are_one_line_errors(args, needles, tmp_path, run_cli):
    out = tmp_path / "run"
    code, _, err = run_cli("train", "--task", TINY, "--out", str(out), "--no-progress", *args)
    line = _error_line(err)
    assert code == 2 and all(n in line for n in needles), line
    assert not out.exists()  # refused before any directory is made


@pytest.fixture(scope="module")
def agent(tmp_path_factory) -> Path:
    from ask4help.agents.registry import AGENT_KIND
    from ask4help.checkpoint import observation_spec, save_checkpoint
    from ask4help.config import AgentConfig, to_dict
    from ask4help.tasks import get_task

    from toy_envs import untrained_agent

    task = get_task(TINY)
    path = tmp_path_factory.mktemp("agent") / "agent.safetensors"
    meta = {
        "kind": AGENT_KIND,
        "task": TINY,
        "observation_spec": observation_spec(task.env("train-ask").observation_space),
        "model_config": to_dict(AgentConfig()),
    }
    save_checkpoint(path, untrained_agent(TINY).state_dict(), meta)
    return path


def _train(out: Path, agent: Path, *extra: str) -> tuple[int, str]:
    from ask4help.cli.app import main

    try:
        main(["train", *RUN, "--agent", str(agent), "--out", str(out), *extra])
    except SystemExit as e:
        return int(e.code or 0), ""
    return 0, ""


@pytest.fixture(scope="module")
def eval_run(agent, tmp_path_factory):
    """A tiny run evaluated every update (4 evaluations), checkpointed every update."""
    out = tmp_path_factory.mktemp("eval") / "run"
    assert _train(out, agent, *EVAL)[0] == 0
    return out


def _evaluations(run: Path) -> dict:
    record = json.loads((run / "evaluations.json").read_text())
    for e in record["evaluations"]:
        e.pop("seconds")
    return record


@pytest.mark.slow
def test_the_run_measures_logs_and_keeps_the_best_policy(eval_run, agent, run_cli):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    record = _evaluations(eval_run)
    assert [e["frame"] for e in record["evaluations"]] == [256, 512, 768, 1024]
    families = {r["family"] for r in record["baselines"]["rows"]}
    assert families == {"Naive Helper", "M x N", "agent alone", "expert alone"}
    assert record["baselines"]["oracle"] and record["episodes"] == 8 and record["split"] == "calib"
    assert record["stopped"] is None
    for e in record["evaluations"]:
        assert [s["level"] for s in e["summary"]] == [0.8, 0.9, 0.95] and len(e["points"]) == 8
    best = min(record["evaluations"], key=lambda e: (e["score"], e["frame"]))
    assert record["best"]["frame"] == best["frame"] and record["best"]["score"] == best["score"]
    tb = EventAccumulator(str(eval_run / "tb"))
    tb.Reload()
    tags = set(tb.Tags()["scalars"])
    assert {"eval/score", "eval/best_score", "eval/ask4help/best_success", "eval/oracle/help_at_90"} <= tags
    assert [(s.step, pytest.approx(s.value)) for s in tb.Scalars("eval/score")] == [
        (e["frame"], e["score"]) for e in record["evaluations"]
    ]
    # best.safetensors: the policy at that evaluation, with its frame count, and a policy evaluate reads
    assert read_checkpoint_meta(eval_run / "best.safetensors")["steps"] == best["frame"]
    assert json.loads((eval_run / "best.json").read_text())["frame"] == best["frame"]
    at_best = eval_run / "checkpoints" / f"step_{best['frame']:012d}" / "model.safetensors"
    assert same_weights(eval_run / "best.safetensors", at_best)
    code, out, err = run_cli(
        "evaluate", "--task", TINY, "--agent", str(agent), "--policy", str(eval_run / "best.safetensors"),
        "--episodes", "4", "--json",
    )  # fmt: skip
    assert code == 0, err
    assert 0.0 <= json.loads(out)["success"] <= 1.0


@pytest.mark.slow
def test_evaluations_leave_the_training_unchanged(eval_run, agent, tmp_path):
    plain = tmp_path / "plain"
    assert _train(plain, agent)[0] == 0
    assert same_weights(plain / "model.safetensors", eval_run / "model.safetensors")
    assert not (plain / "evaluations.json").exists() and not (plain / "best.safetensors").exists()


@pytest.mark.slow
def test_resume_with_evaluations_is_exact(eval_run, agent, tmp_path, run_cli):
    cut = killed_copy(eval_run, tmp_path / "cut", keep_steps=512)
    code, _, err = run_cli("train", "--resume", str(cut), "--eval-every", "512", "--no-progress")
    assert code == 2 and "--eval-every 512 (the run's: 256)" in _error_line(err)
    code, _, err = run_cli("train", "--resume", str(cut), "--no-progress")  # the run's evaluations
    assert code == 0, err
    assert same_weights(cut / "model.safetensors", eval_run / "model.safetensors")
    assert same_weights(cut / "best.safetensors", eval_run / "best.safetensors")
    assert _evaluations(cut) == _evaluations(eval_run)
    assert "eval @ 768 frames" in err and "eval @ 512 frames" not in err  # measured after the cut only


@pytest.mark.slow
def test_a_plateau_stops_the_run_and_a_resume_keeps_it_stopped(agent, tmp_path, run_cli):
    run = tmp_path / "run"
    # nothing counts as improving: the first evaluation sets the mark, the second ends the run
    code, _, err = run_cli(
        "train", *RUN, "--agent", str(agent), "--out", str(run), *EVAL,
        "--stop-on-plateau", "1", "--plateau-min-delta", "1",
    )  # fmt: skip
    assert code == 0, err
    assert "stopped on plateau at 512 frames" in err
    record = _evaluations(run)
    assert [e["frame"] for e in record["evaluations"]] == [256, 512]
    assert record["stopped"]["frame"] == 512 and "plateau" in record["stopped"]["reason"]
    assert read_checkpoint_meta(run / "model.safetensors")["steps"] == 512  # the final model, at the stop
    assert sorted(d.name for d in (run / "checkpoints").iterdir()) == ["step_000000000256", "step_000000000512"]
    weights = load_checkpoint(run / "model.safetensors")[0]
    code, _, err = run_cli("train", "--resume", str(run), "--no-progress")
    assert code == 0, err
    assert "stopped earlier" in err and "eval @" not in err
    assert same_weights(run / "model.safetensors", weights)
    assert read_checkpoint_meta(run / "model.safetensors")["steps"] == 512


@pytest.mark.slow
def test_resume_is_exact_when_the_pipeline_drains_for_the_plateau(agent, tmp_path, run_cli):
    """With --stop-on-plateau the overlapped rollouts drain before every evaluation (the run may stop
    there): a resumed run drains at the same updates and ends with the same weights."""
    full = tmp_path / "full"
    assert _train(full, agent, *EVAL, "--stop-on-plateau", "10")[0] == 0  # 4 evaluations: never stops
    assert json.loads((full / "config.json").read_text())["ppo"]["overlap"] is True
    cut = killed_copy(full, tmp_path / "cut", keep_steps=256)
    code, _, err = run_cli("train", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    assert same_weights(cut / "model.safetensors", full / "model.safetensors")
    assert _evaluations(cut) == _evaluations(full) and _evaluations(full)["stopped"] is None

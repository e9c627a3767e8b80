"""The human report from a trials DB, replays of a helper's episodes (``ask4help replay``), the
recorded trials' replays served by ``human serve``, and the one-step driver under all of them."""

from __future__ import annotations

import asyncio
import io
import json
import statistics
import urllib.error
import urllib.request

import pytest
from PIL import Image

from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.helpers import Ask4HelpHelper, NaiveHelper
from ask4help.evaluation.stepper import EpisodeStepper, StepRecord
from ask4help.help.problem import HelpProblem
from ask4help.human.db import TrialDB

from human_server import REWARD_CONFIG, LiveServer, play, two_episode_study
from toy_envs import problem

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def study():
    return two_episode_study()


def test_stepping_one_episode_gives_run_helpers_metrics(study):
    """The driver of the page and the replays is the evaluation itself, one step at a time."""
    for k, helper in ((0, lambda: Ask4HelpHelper(study.policy, REWARD_CONFIG)), (1, lambda: NaiveHelper(0.3))):
        stepper = EpisodeStepper(
            HelpProblem(study.task, study.setup, study.agent, expert=study.task.make_expert()),
            helper(),
            "val",
            study.episodes[k],
            7 + k,
            REWARD_CONFIG,
        )
        records = []
        while not stepper.done:
            records.append(stepper.step())
        ref = run_helper(
            problem(study.setup, study.agent, expert=study.task.make_expert()),
            helper(),
            [study.episodes[k]],
            "val",
            num_envs=1,
            seed=7 + k,
        )[0]
        ref.pop("over_ask")  # run_helper compares with the agent alone too (common random numbers)
        assert stepper.metrics == ref
        assert [r.t for r in records] == list(range(int(ref["episode_length"])))
        assert sum(r.expert_acted for r in records) == ref["expert_actions"] > 0
        assert records[-1].metrics == ref and all(r.metrics is None for r in records[:-1])


def _fill(db: TrialDB) -> dict:
    """Two participants' trials written by hand: what the report must say about them."""
    rows = {
        "ann": [(1.0, 0.5, 20, 0.2, [1.5, 2.5]), (0.0, 0.0, 150, 0.1, [4.0])],
        "bob": [(1.0, 1.0, 10, 0.3, [0.5, 0.7, 0.9])],
    }
    expert = {"success": 1.0, "spl": 0.8, "episode_length": 12.0, "expert_proportion": 0.25}
    for p, trials in rows.items():
        db.ensure_participant(p)
        for k, (sr, spl, el, ep, rts) in enumerate(trials):
            tid = db.start_trial(
                participant=p,
                episode_index=k,
                task="objectnav",
                split="val",
                scene="val-0",
                episode_id=f"val-0/{k}",
                episode_ref={"list_index": k},
                seed=k,
                reward_config=22,
                policy="shipped:p",
                policy_checksum="c",
                agent="shipped:a",
                agent_checksum="c",
                expert_metrics=expert,
            )
            for t in range(el):
                last = t == el - 1
                who = "expert" if t < len(rts) else "agent"
                outcome = {
                    "success": sr,
                    "spl": spl,
                    "episode_length": float(el),
                    "expert_proportion": ep,
                    "expert_actions": float(len(rts)),
                }
                step = StepRecord(t, who == "expert", who == "expert", 0, outcome if last else None)
                db.record_step(tid, step, "MoveAhead", rts[t] if who == "expert" else None, None)
    db.ensure_participant("cy")
    db.start_trial(
        participant="cy",
        episode_index=0,
        task="objectnav",
        split="val",
        scene="val-0",
        episode_id="val-0/0",
        episode_ref={"list_index": 0},
        seed=0,
        reward_config=22,
        policy="shipped:p",
        policy_checksum="c",
        agent="shipped:a",
        agent_checksum="c",
    )
    db.abort_running("tab closed for good")
    return rows


def test_report_prints_the_human_row(tmp_path, run_cli):
    path = tmp_path / "trials.sqlite"
    db = TrialDB(path)
    rows = _fill(db)
    db.close()
    code, out, err = run_cli("human", "report", "--db", str(path), "--json")
    assert code == 0, err
    rep = json.loads(out)
    ann = rep["participants"]["ann"]
    assert ann["episodes"] == 2 and ann["aborted"] == 0
    assert ann["human"] == pytest.approx({"EP": 0.15, "SR": 0.5, "SPL": 0.25, "EL": 85.0})
    assert ann["median_response_s"] == pytest.approx(2.5) and ann["help_requests"] == 3
    assert rep["participants"]["cy"]["episodes"] == 0 and rep["participants"]["cy"]["aborted"] == 1
    overall = rep["overall"]
    assert overall["episodes"] == 3 and overall["aborted"] == 1
    assert overall["human"] == pytest.approx({"EP": 0.2, "SR": 2 / 3, "SPL": 0.5, "EL": 60.0})
    assert overall["algorithmic_expert"] == pytest.approx({"EP": 0.25, "SR": 1.0, "SPL": 0.8, "EL": 12.0})
    every_rt = [r for trials in rows.values() for *_, rts in trials for r in rts]
    assert overall["median_response_s"] == pytest.approx(statistics.median(every_rt))
    code, out, _ = run_cli("human", "report", "--db", str(path), "--json-out", str(tmp_path / "report.json"))
    assert code == 0 and json.loads((tmp_path / "report.json").read_text()) == rep  # the table still printed
    overall_line = next(line for line in out.splitlines() if line.startswith("overall"))
    assert overall_line.split()[1:4] == ["3", "1", "0.200"] and "0.667" in overall_line


def _gif_frames(data: bytes) -> list[tuple[int, int, int]]:
    """Each frame's top-left pixel: the frame colour (red = the expert's step)."""
    im = Image.open(io.BytesIO(data))
    out = []
    for i in range(im.n_frames):
        im.seek(i)
        out.append(im.convert("RGB").getpixel((1, 1)))
    return out


@pytest.mark.slow
def test_replay_writes_a_gif_per_episode_and_an_index(tmp_path, run_cli):
    out = tmp_path / "replays"
    code, stdout, err = run_cli(
        "replay", "--episodes", "2", "--reward-config", str(REWARD_CONFIG), "--seed", "3", "--out", str(out)
    )
    assert code == 0, err
    meta = json.loads((out / "replays.json").read_text())
    index = (out / "index.html").read_text()
    assert meta["reward_config"] == REWARD_CONFIG and len(meta["episodes"]) == 2
    assert meta["views"] == ["the agent's egocentric view", "the top-down map"]  # what index.html says it draws
    assert "draws 2 views: the agent&#x27;s egocentric view and the top-down map side by side." in index
    for row in meta["episodes"]:
        assert f"src='{row['file']}'" in index
        frames = _gif_frames((out / row["file"]).read_bytes())
        assert len(frames) == row["episode_length"] == len(row["expert_steps"])
        assert [f == (220, 20, 20) for f in frames] == [bool(e) for e in row["expert_steps"]]
        assert sum(row["expert_steps"]) == row["expert_actions"]
    assert any(sum(r["expert_steps"]) for r in meta["episodes"])
    assert sorted(p.name for p in out.iterdir()) == [
        "episode_000.gif",
        "episode_001.gif",
        "index.html",
        "replays.json",
    ]


@pytest.mark.slow
def test_replay_deploys_by_target_as_evaluate_does(tmp_path, run_cli):
    """``replay --target-success S`` plays the configuration ``evaluate --target-success S`` picks."""
    code, stdout, err = run_cli(
        "evaluate", "--helper", "ask4help", "--target-success", "0.9", "--episodes", "1", "--json"
    )
    assert code == 0, err
    picked = json.loads(stdout)["reward_config"]
    out = tmp_path / "by_target"
    code, _, err = run_cli("replay", "--episodes", "1", "--target-success", "0.9", "--out", str(out))
    assert code == 0, err
    assert json.loads((out / "replays.json").read_text())["reward_config"] == picked
    code, _, err = run_cli("replay", "--helper", "nh", "--p", "0.2", "--target-success", "0.9", "--out", str(out))
    assert code == 2 and "are for --helper ask4help" in err


@pytest.mark.slow
def test_served_trials_page_and_replay_of_a_recorded_trial(study, tmp_path):
    with LiveServer(study, tmp_path / "trials.sqlite") as live:
        asyncio.run(play(live, "ann"))
        (first, _) = live.db.trials()
        page = urllib.request.urlopen(f"{live.url}/trials", timeout=30).read().decode()
        assert "ann" in page and f"/trials/{first['id']}.gif" in page and "complete" in page
        gif = urllib.request.urlopen(f"{live.url}/trials/{first['id']}.gif", timeout=30).read()
        steps = live.db.steps(first["id"])
        assert [f == (220, 20, 20) for f in _gif_frames(gif)] == [s["who"] == "expert" for s in steps]
        for bad in ("999", "x"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(f"{live.url}/trials/{bad}.gif", timeout=30)
            assert e.value.code == 404
        assert "Ask4Help: you are the expert" in urllib.request.urlopen(live.url, timeout=30).read().decode()
    assert {p.name for p in tmp_path.iterdir()} <= {"trials.sqlite", "trials.sqlite-wal", "trials.sqlite-shm"}


@pytest.mark.slow
def test_demo_writes_replays_next_to_its_report_for_every_task(tmp_path, run_cli, monkeypatch):
    """The sweep part of the demo is the sweep's own tests' business (it takes minutes): here it
    is replaced, and the replays the demo adds are real, one folder per task."""
    import ask4help.cli.sweep as sweep_cli

    swept = []

    grids = {}

    def quick_sweep(task, split, files, out, cfg, episodes, how):  # the demo hands down the task as given
        swept.append((task, split, out.name))
        grids[task] = how.fit
        out.mkdir(parents=True, exist_ok=True)
        return {}

    def quick_fits(tasks, files, cfg, episodes, workers):  # the grids fitted at once, before any sweep
        assert not swept
        return {ref: (cfg, f"grid of {ref}") for ref, _ in tasks}

    monkeypatch.setattr(sweep_cli, "_sweep", quick_sweep)
    monkeypatch.setattr(sweep_cli, "_fit_grids", quick_fits)
    monkeypatch.setattr(sweep_cli, "_print_points", lambda results, metrics: None)
    code, out, err = run_cli("demo", "--out", str(tmp_path / "demo"))
    assert code == 0, err
    swept_tasks = ("objectnav", "rearrangement", "objectnav3d")
    assert swept == [
        ("objectnav", "val", "objectnav"),
        ("rearrangement", "val", "rearrangement"),
        ("objectnav3d", "val", "objectnav3d"),
    ]
    for task in ("objectnav", "rearrangement", "objectnav3d"):
        meta = json.loads((tmp_path / "demo" / task / "replays" / "replays.json").read_text())
        assert len(meta["episodes"]) == 3 and meta["helper"] == "ask4help"
        assert meta["task"] == task and meta["split"] == "val"
        assert (
            f"--target-success 0.9) on {task}/val" in (tmp_path / "demo" / task / "replays" / "index.html").read_text()
        )
        assert all((tmp_path / "demo" / task / "replays" / r["file"]).stat().st_size > 1000 for r in meta["episodes"])
    assert out.count("replays in") == 3
    # written in the background process, the files of an in-process run (rearrangement's: the quickest)
    from ask4help.cli.common import resolve_task
    from ask4help.evaluation.replay import demo_replays

    demo_replays(tmp_path / "serial", resolve_task("rearrangement"))
    background = tmp_path / "demo" / "rearrangement" / "replays"
    assert sorted(p.name for p in background.iterdir()) == sorted(p.name for p in (tmp_path / "serial").iterdir())
    for p in (tmp_path / "serial").iterdir():
        assert (background / p.name).read_bytes() == p.read_bytes(), p.name
    # each task's sweep takes its fitted grid (the fit itself: tests/test_user_frictions.py)
    assert {task: fit[1] for task, fit in grids.items()} == {t: f"grid of {t}" for t in swept_tasks}
    # a task without a shipped policy is refused before anything runs, nothing written
    code, _, err = run_cli("demo", "--task", "rearrangement-tiny", "--out", str(tmp_path / "none"))
    assert code != 0 and "ships no Ask4Help policy" in err and not (tmp_path / "none").exists()

"""Resume through the real CLI: exact (bit-identical weights on this machine) or a clear refusal.

A kill at a checkpoint boundary is reproduced by removing what a killed run would not have written
yet (later checkpoints, the final model): the checkpoints that remain were written by the same
seeded run, so continuing from them must end with the uninterrupted run's weights.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from ask4help.checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint

from toy_envs import killed_copy, same_weights

TINY = "objectnav-tiny"
RUN = ("--steps", "1024", "--envs", "4", "--checkpoint-every", "256", "--no-progress")


def _error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """An uninterrupted tiny train-agent run: checkpoints at 256, 512, 768, 1024 frames."""
    from ask4help.cli.app import main

    out = tmp_path_factory.mktemp("resume") / "full"
    try:
        main(["train-agent", "--task", TINY, "--out", str(out), *RUN])
    except SystemExit as e:
        assert not e.code
    return out


@pytest.mark.slow
def test_train_agent_resume_takes_the_task_from_the_run(full_run, tmp_path, run_cli):
    """`train-agent --resume DIR` (the README's form) continues the tiny-task run as a tiny-task run."""
    cut = killed_copy(full_run, tmp_path / "cut", keep_steps=512)
    code, out, err = run_cli("train-agent", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    assert json.loads(out.strip().splitlines()[-1])["global_step"] == 1024
    assert same_weights(full_run / "model.safetensors", cut / "model.safetensors")
    cfg = json.loads((cut / "config.json").read_text())
    assert cfg["run"]["task"] == TINY and cfg["ppo"] == json.loads((full_run / "config.json").read_text())["ppo"]
    from ask4help.rl.run_dir import read_run
    from ask4help.runs import AgentRun

    run, _ = read_run(cut)
    assert run == read_run(full_run)[0] and isinstance(run, AgentRun) and run.task == TINY
    assert run.ppo.total_steps == 1024 and run.ppo.checkpoint_every == 256
    assert cfg["run"]["command"] == json.loads((full_run / "config.json").read_text())["run"]["command"]


@pytest.mark.slow
def test_resume_refuses_flags_that_differ(full_run, tmp_path, run_cli):
    cut = killed_copy(full_run, tmp_path / "cut", keep_steps=512)
    for flags, words in (
        (("--task", "objectnav"), ("--task objectnav", TINY)),
        (("--steps", "2048"), ("--steps 2048", "1024")),
        (("--seed", "5"), ("--seed 5",)),
        (("--out", str(tmp_path / "elsewhere")), ("different directories",)),
        (("--overwrite",), ("--overwrite",)),
    ):
        code, _, err = run_cli("train-agent", "--resume", str(cut), "--no-progress", *flags)
        line = _error_line(err)
        assert code == 2 and all(w in line for w in words), (flags, line)
    assert not (cut / "model.safetensors").exists()  # nothing was trained


@pytest.mark.slow
def test_a_run_killed_after_its_final_checkpoint_gets_its_model(full_run, tmp_path, run_cli):
    cut = killed_copy(full_run, tmp_path / "cut", keep_steps=None)  # every checkpoint, no model
    code, _, err = run_cli("train-agent", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    assert read_checkpoint_meta(cut / "model.safetensors")["steps"] == 1024
    assert same_weights(full_run / "model.safetensors", cut / "model.safetensors")


@pytest.mark.slow
def test_a_corrupt_newest_checkpoint_is_skipped_with_a_warning(full_run, tmp_path, run_cli):
    cut = killed_copy(full_run, tmp_path / "cut", keep_steps=768)
    state = cut / "checkpoints" / "step_000000000768" / "trainer_state.safetensors"
    state.write_bytes(state.read_bytes()[:300])  # torn by a crash of the disk, not by our writer
    code, _, err = run_cli("train-agent", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    warning = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "step_000000000768" in warning[0] and "step_000000000512" in warning[0], err
    assert same_weights(full_run / "model.safetensors", cut / "model.safetensors")


@pytest.mark.slow
def test_edited_trainer_state_is_refused_with_the_field(full_run, tmp_path, run_cli):
    cut = killed_copy(full_run, tmp_path / "cut", keep_steps=256)
    state = cut / "checkpoints" / "step_000000000256" / "trainer_state.safetensors"
    tensors, meta = load_checkpoint(state)
    meta["extra"]["update"] = "two"
    save_checkpoint(state, tensors, meta)
    code, _, err = run_cli("train-agent", "--resume", str(cut), "--no-progress")
    line = _error_line(err)
    assert code == 2 and "extra.update" in line and "step_000000000256" in line, line
    cfg = json.loads((cut / "config.json").read_text())
    cfg["ppo"]["num_envs"] = "4"
    (cut / "config.json").write_text(json.dumps(cfg))
    code, _, err = run_cli("train-agent", "--resume", str(cut), "--no-progress")
    line = _error_line(err)
    assert code == 2 and "ppo.num_envs" in line, line


@pytest.mark.slow
def test_a_finished_run_is_never_overwritten_unless_asked(full_run, tmp_path, run_cli):
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    before = (run / "model.safetensors").read_bytes()
    code, _, err = run_cli("train-agent", "--task", TINY, "--out", str(run), *RUN)
    line = _error_line(err)
    assert code == 2 and "not empty" in line and "--resume" in line and "--overwrite" in line, line
    assert (run / "model.safetensors").read_bytes() == before
    (run / "notes.txt").write_text("mine")
    code, _, err = run_cli(
        "train-agent",
        "--task",
        TINY,
        "--out",
        str(run),
        "--steps",
        "256",
        "--envs",
        "4",
        "--no-progress",
        "--overwrite",
        "--seed",
        "1",
    )
    assert code == 0, err
    assert read_checkpoint_meta(run / "model.safetensors")["steps"] == 256
    assert sorted(d.name for d in (run / "checkpoints").iterdir()) == ["step_000000000256"]  # old ones gone
    assert (run / "notes.txt").read_text() == "mine"  # only the run's own files are replaced


def test_two_runs_never_share_a_directory(tmp_path, run_cli):
    """A second run into a directory another process is training in is refused, not lost."""
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from ask4help.outputs import RunDirectory; "
            f"r = RunDirectory({str(out)!r}); print('locked', flush=True); sys.stdin.read()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        code, _, err = run_cli("train-agent", "--task", TINY, "--out", str(out), *RUN)
        line = _error_line(err)
        assert code == 2 and "in use by another ask4help run" in line and f"pid {holder.pid}" in line, line
        code, _, err = run_cli("train", "--task", TINY, "--out", str(out), "--no-progress")
        assert code == 2 and "in use" in _error_line(err)
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    # the holder has exited: the kernel dropped its lock, the directory can be used
    code, _, err = run_cli(
        "train-agent", "--task", TINY, "--out", str(out), "--steps", "256", "--envs", "4", "--no-progress"
    )
    assert code == 0, err


@pytest.fixture(scope="module")
def help_run(full_run, tmp_path_factory):
    """A tiny Ask4Help run for the agent of ``full_run``, with checkpoints at 256 and 512 frames."""
    from ask4help.cli.app import main

    root = tmp_path_factory.mktemp("help")
    agent = root / "agent.safetensors"
    shutil.copy(full_run / "model.safetensors", agent)
    out = root / "run"
    try:
        main(
            [
                "train",
                "--task",
                TINY,
                "--agent",
                str(agent),
                "--out",
                str(out),
                "--steps",
                "512",
                "--envs",
                "4",
                "--checkpoint-every",
                "256",
                "--reward-configs",
                "paper",
                "--no-progress",
            ]
        )
    except SystemExit as e:
        assert not e.code
    return out, agent


@pytest.mark.slow
def test_train_resume_uses_the_runs_agent_and_refuses_another(help_run, full_run, tmp_path, run_cli):
    run, agent = help_run
    cut = killed_copy(run, tmp_path / "cut", keep_steps=256)
    # another agent (same architecture, other weights): refused by checksum
    other = tmp_path / "other_agent.safetensors"
    tensors, meta = load_checkpoint(full_run / "checkpoints" / "step_000000000256" / "model.safetensors")
    save_checkpoint(other, tensors, meta)
    code, _, err = run_cli("train", "--resume", str(cut), "--agent", str(other), "--no-progress")
    line = _error_line(err)
    assert code == 2 and "not the run's" in line and "checksum" in line, line
    # no --agent: the run's own agent (recorded in config.json), and every setting of the run
    code, _, err = run_cli("train", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    assert same_weights(run / "model.safetensors", cut / "model.safetensors")
    meta = read_checkpoint_meta(cut / "model.safetensors")
    assert meta["model_config"] == read_checkpoint_meta(run / "model.safetensors")["model_config"]
    # the run's agent gone and none given: a clear refusal, not the shipped agent
    cut2 = killed_copy(run, tmp_path / "cut2", keep_steps=256)
    moved = agent.with_name("moved.safetensors")
    os.replace(agent, moved)
    try:
        code, _, err = run_cli("train", "--resume", str(cut2), "--no-progress")
        line = _error_line(err)
        assert code == 2 and "frozen agent" in line and "--agent" in line, line
        code, _, err = run_cli("train", "--resume", str(cut2), "--agent", str(moved), "--no-progress")
        assert code == 0, err
    finally:
        os.replace(moved, agent)

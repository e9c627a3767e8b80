"""``ask4help migrate``: each older format is built here from a current file by the inverse change;
the readers refuse it in one line naming the command, the migration converts it back into exactly
the current file (tensors byte-identical), and does nothing to a current one. Every shipped file
reads as current, so none relies on a reader's branch for older files."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest

from ask4help.checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.evaluation.migrate import plan, tensor_bytes
from ask4help.shipped import shipped_checkpoint, shipped_dir

ROOT = Path(__file__).resolve().parents[1]
OFFICIAL = shipped_checkpoint("ask4help_objectnav_official_inputs.safetensors")  # no time / action inputs, unscaled
REARRANGEMENT = shipped_checkpoint("ask4help_rearrangement.safetensors")  # a run on the reference engine


def _drop(data: dict, *paths: str) -> None:
    for path in paths:
        *parents, last = path.split(".")
        d = data
        for k in parents:
            d = d[k]
        del d[last]


def _older_checkpoint(src: Path, dst: Path, *paths: str) -> Path:
    """``src`` as an older ask4help wrote it: the fields ``paths`` (dotted, in the metadata) absent."""
    tensors, meta = load_checkpoint(src)
    _drop(meta, *paths)
    save_checkpoint(dst, tensors, meta)
    return dst


def _one_line_naming_migrate(message: str, file: Path) -> None:
    assert "\n" not in message and f"ask4help migrate {file}" in message, message
    assert "older ask4help" in message, message


HELP_SETUP_OLD = tuple(
    f"model_config.help_setup.{k}"
    for k in (
        "loop.progress_obs",
        "loop.action_obs",
        "loop.horizon",
        "policy.progress_embed",
        "policy.agent_action_embed",
        "rewards.scale_by_fail_cost",
        "rewards.task_reward_weight",
    )
)
RUN_OLD = ("extra.run.engine", "extra.run.feature_cache", "extra.run.ppo.overlap", "extra.run.ppo.seq_len")


@pytest.mark.parametrize(
    "src, paths",
    [(OFFICIAL, HELP_SETUP_OLD), (REARRANGEMENT, RUN_OLD)],
    ids=["help-setup-before-time-inputs-and-scaling", "run-before-engines"],
)
def test_an_older_checkpoint_is_refused_then_migrated_to_the_current_file(tmp_path, run_cli, src, paths):
    from ask4help.help.loading import load_agent_or_default, load_help_policy
    from ask4help.tasks import get_task

    old = _older_checkpoint(src, tmp_path / "policy.safetensors", *paths)
    before = old.read_bytes()
    with pytest.raises(CheckpointError) as e:
        read_checkpoint_meta(old)
    _one_line_naming_migrate(str(e.value), old)
    assert paths[0] in str(e.value)
    code, _, err = run_cli(
        "evaluate",
        "--task",
        read_checkpoint_meta(src)["task"],
        "--helper",
        "ask4help",
        "--policy",
        str(old),
        "--reward-config",
        "0",
        "--episodes",
        "1",
    )
    assert code == 2 and err.count("\n") == 1 and f"ask4help migrate {old}" in err, err
    assert old.read_bytes() == before  # a refusal changes nothing

    code, out, err = run_cli("migrate", str(old))
    assert code == 0 and "migrated" in out and "tensors byte-identical" in out, (out, err)
    assert read_checkpoint_meta(old) == read_checkpoint_meta(src)  # exactly the current file's metadata
    assert tensor_bytes(old.read_bytes()) == tensor_bytes(src.read_bytes()) == tensor_bytes(before)
    task = get_task(read_checkpoint_meta(src)["task"])
    agent, _ = load_agent_or_default(task, None)
    _, setup, _ = load_help_policy(old, task, agent)  # the reader accepts it
    assert setup == load_help_policy(src, task, agent)[1]
    assert not list(tmp_path.glob("*.bak"))  # a backup only when asked

    migrated = old.read_bytes()
    code, out, _ = run_cli("migrate", str(old))  # idempotent
    assert code == 0 and out.strip() == f"{old}: up to date (checkpoint)" and old.read_bytes() == migrated


def test_check_writes_nothing_and_backup_keeps_the_old_file(tmp_path, run_cli):
    old = _older_checkpoint(OFFICIAL, tmp_path / "p.safetensors", *HELP_SETUP_OLD)
    before = old.read_bytes()
    code, out, _ = run_cli("migrate", "--check", str(old))
    assert code == 1 and out.startswith(f"{old}: would migrate (checkpoint lacking ") and old.read_bytes() == before
    code, out, _ = run_cli("migrate", "--check", str(OFFICIAL))
    assert code == 0 and "up to date" in out
    code, out, _ = run_cli("migrate", "--backup", str(old))
    assert code == 0 and (tmp_path / "p.safetensors.bak").read_bytes() == before
    assert plan(old)[0].current and not list(tmp_path.glob(".*.tmp"))  # written through a temporary file


def _run_dir(root: Path, src: Path) -> tuple[Path, dict]:
    """A run directory in the current format (``config.json`` as ``PPOTrainer.write_config`` writes
    it, around ``src``'s run), its model checkpoint a copy of ``src``."""
    meta = read_checkpoint_meta(src)
    run_meta = {k: meta[k] for k in ("kind", "task", "model_config", "command", "observation_spec")}
    run_meta["extra"] = {k: v for k, v in meta["extra"].items() if k not in ("update", "ppo_config")}
    config = {"ppo": meta["extra"]["run"]["ppo"], "run": run_meta, "autoreset_mode": "NextStep", "world_size": 1}
    root.mkdir()
    (root / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True, default=str) + "\n")
    shutil.copy(src, root / "model.safetensors")
    return root, config


def test_a_run_directory_from_before_runs_were_values(tmp_path, run_cli):
    from ask4help.rl.run_dir import read_run

    current, config = _run_dir(tmp_path / "current", REARRANGEMENT)
    want, _ = read_run(current)
    old_config = copy.deepcopy(config)
    del old_config["run"]["extra"]["run"]  # written before runs were values
    old, _ = _run_dir(tmp_path / "old", REARRANGEMENT)
    (old / "config.json").write_text(json.dumps(old_config, indent=2, sort_keys=True) + "\n")
    step = old / "checkpoints" / "step_64"
    step.mkdir(parents=True)
    _older_checkpoint(OFFICIAL, step / "model.safetensors", *HELP_SETUP_OLD)
    with pytest.raises(Ask4HelpError) as e:
        read_run(old)
    _one_line_naming_migrate(str(e.value), old)
    code, _, err = run_cli("train", "--resume", str(old))
    assert code == 2 and f"ask4help migrate {old}" in err and err.count("\n") == 1, err

    code, out, err = run_cli("migrate", str(old))
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == f"{old / 'config.json'}: migrated (run config lacking run.extra.run)"
    assert any(f"{step / 'model.safetensors'}: migrated" in line for line in lines)
    assert f"{old / 'model.safetensors'}: up to date (checkpoint)" in lines
    assert (old / "config.json").read_text() == (current / "config.json").read_text()  # what the writer writes
    assert read_run(old)[0] == want  # resumes as the run it was
    assert tensor_bytes((step / "model.safetensors").read_bytes()) == tensor_bytes(OFFICIAL.read_bytes())
    code, out, _ = run_cli("migrate", "--check", str(old))
    assert code == 0 and all("up to date" in line for line in out.splitlines())


def test_sweep_results_from_before_plot_metrics(tmp_path, run_cli):
    src = ROOT / "docs" / "results" / "results.json"
    data = json.loads(src.read_text())
    del data["plot_metrics"], data["run"]["episodes"]  # the report plotted SPL; episodes: None, every one
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "results.json").write_text(json.dumps(data, indent=1) + "\n")
    code, _, err = run_cli("report", str(sweep))
    assert code == 2 and f"ask4help migrate {sweep / 'results.json'}" in err and err.count("\n") == 1, err
    assert "plot_metrics" in err and not (sweep / "report.md").exists()

    code, out, _ = run_cli("migrate", str(sweep))
    assert code == 0 and "migrated (sweep results lacking plot_metrics, run.episodes)" in out
    assert (sweep / "results.json").read_bytes() == src.read_bytes()  # exactly what the sweep wrote
    code, _, err = run_cli("report", str(sweep))
    assert code == 0, err


@pytest.mark.parametrize(
    "name, content, words",
    [
        ("notes.txt", "hello", "not a file ask4help migrates"),
        ("missing.safetensors", None, "no such file or directory"),
        ("foreign.safetensors", b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ", "not an ask4help checkpoint"),
        ("x.calibration.json", '{"configs": []}', "calibration file"),
        ("results.json", "[1]", "not a sweep's results.json"),
    ],
)
def test_unknown_or_broken_files_are_one_line_errors_and_nothing_is_written(tmp_path, run_cli, name, content, words):
    old = _older_checkpoint(OFFICIAL, tmp_path / "old.safetensors", *HELP_SETUP_OLD)
    before = old.read_bytes()
    bad = tmp_path / name
    if isinstance(content, bytes):
        bad.write_bytes(content)
    elif content is not None:
        bad.write_text(content)
    code, out, err = run_cli("migrate", str(old), str(bad))
    assert code == 2 and out == "" and err.startswith("error: ") and err.count("\n") == 1, (out, err)
    assert words in err, err
    assert old.read_bytes() == before  # every path is read before any is written


def test_a_directory_that_is_neither_a_run_nor_a_sweep(tmp_path, run_cli):
    code, _, err = run_cli("migrate", str(tmp_path))
    assert code == 2 and "without config.json or results.json" in err


def test_every_shipped_file_reads_as_current():
    """No shipped file needs a reader's branch for older files (none is left to need)."""
    files = [
        *sorted(shipped_dir().glob("*.safetensors")),
        *sorted(shipped_dir().glob("*.calibration.json")),
        *sorted((ROOT / "docs").glob("results*/results.json")),
        ROOT / "examples" / "minigrid_lavagap" / "agent.safetensors",
    ]
    assert len(files) >= 30
    older = [f"{c.path.name}: {c.older}" for f in files for c in plan(f) if not c.current]
    assert older == []

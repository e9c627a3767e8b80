"""Every bad input through the real CLI: one ``error:`` line naming what was expected, exit code 2,
no traceback, and no file lost or changed. One row per input found to misbehave; add a row for
every new one. Only inputs refused before any long work are here (each row takes well under a
second, the checkpoints are built once per module)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from ask4help.checkpoint import load_checkpoint, save_checkpoint
from ask4help.shipped import shipped_checkpoint

AGENT = shipped_checkpoint("agent_objectnav.safetensors")
POLICY = shipped_checkpoint("ask4help_objectnav.safetensors")


def _edited(src: Path, dst: Path, edit_meta=None, edit_tensors=None) -> Path:
    tensors, meta = load_checkpoint(src)
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
    save_checkpoint(dst, tensors, meta)
    return dst


def _set(path: str, value):
    """An edit that sets ``meta[a][b]...`` (``path`` = "a.b...") to ``value``."""
    keys = path.split(".")

    def edit(meta):
        d = meta
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value

    return edit


def _nan(tensors):
    k = next(k for k, v in tensors.items() if v.is_floating_point())
    tensors[k] = tensors[k].clone()
    tensors[k].view(-1)[0] = float("nan")


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Bad files of every kind, and a few good ones to point at."""
    d = tmp_path_factory.mktemp("bad")
    f: dict[str, Path] = {"dir": d}
    f["file"] = d / "a_file.txt"
    f["file"].write_text("not a directory")
    f["fifo"] = d / "fifo.safetensors"
    os.mkfifo(f["fifo"])
    f["agent_gru_neg"] = _edited(AGENT, d / "agent_gru_neg.safetensors", _set("model_config.hidden_size", -5))
    f["agent_gru_str"] = _edited(AGENT, d / "agent_gru_str.safetensors", _set("model_config.hidden_size", "x"))
    f["agent_mc_list"] = _edited(AGENT, d / "agent_mc_list.safetensors", _set("model_config", [1, 2]))
    f["agent_nan"] = _edited(AGENT, d / "agent_nan.safetensors", edit_tensors=_nan)
    f["agent_inf"] = _edited(
        AGENT,
        d / "agent_inf.safetensors",
        edit_tensors=lambda t: t.update({k: torch.full_like(v, float("inf")) for k, v in list(t.items())[:1]}),
    )
    f["agent_steps"] = _edited(AGENT, d / "agent_steps.safetensors", _set("steps", -3))
    hs = "model_config.help_setup"
    f["policy_gru_neg"] = _edited(POLICY, d / "policy_gru_neg.safetensors", _set(f"{hs}.policy.gru_size", -5))
    f["policy_gru_str"] = _edited(POLICY, d / "policy_gru_str.safetensors", _set(f"{hs}.policy.gru_size", "x"))
    f["policy_no_costs"] = _edited(POLICY, d / "policy_no_costs.safetensors", _set(f"{hs}.rewards.fail_costs", []))
    f["policy_neg_cost"] = _edited(POLICY, d / "policy_neg_cost.safetensors", _set(f"{hs}.rewards.fail_costs", [-1.0]))
    f["policy_mc_list"] = _edited(POLICY, d / "policy_mc_list.safetensors", _set("model_config", ["x"]))
    f["policy_task"] = _edited(POLICY, d / "policy_task.safetensors", _set(f"{hs}.task", "objectnav-tiny"))
    f["policy_budget"] = _edited(POLICY, d / "policy_budget.safetensors", _set(f"{hs}.loop.budget", -1))
    f["policy_nan"] = _edited(POLICY, d / "policy_nan.safetensors", edit_tensors=_nan)
    for name, content in (
        ("cal_empty", "{}"),
        ("cal_str", '"x"'),
        ("cal_no_configs", '{"configs": []}'),
        ("cal_bad_row", None),
        ("cal_not_json", "{nope"),
        ("cal_range", None),
    ):
        policy = d / f"{name}.safetensors"
        shutil.copy(POLICY, policy)
        cal = policy.with_name(policy.name.removesuffix(".safetensors") + ".calibration.json")
        if content is None:
            good = json.loads((POLICY.parent / "ask4help_objectnav.calibration.json").read_text())
            if name == "cal_bad_row":
                good["configs"][3]["expert_proportion"] = 1.7
            else:
                good["configs"][0]["reward_config"] = 99
            content = json.dumps(good)
        cal.write_text(content)
        f[name] = policy
    for name, content in (
        ("res_int", "5"),
        ("res_no_points", '{"points": []}'),
        ("res_list", "[1, 2]"),
        ("res_bad_point", '{"points": [{"method": "nh", "param": 0.1}]}'),
    ):
        (d / name).mkdir()
        (d / name / "results.json").write_text(content)
        f[name] = d / name
    (d / "res_missing").mkdir()
    f["res_missing"] = d / "res_missing"
    return f


# (command line with {placeholders} of ``files``, words the one error line must contain)
CASES = [
    # numbers
    ("train-agent --seed -1 --out {dir}/r1", ["--seed", "greater than or equal to 0"]),
    (f"train-agent --seed {2**64} --out {{dir}}/r2", ["--seed"]),
    ("train-agent --steps 0 --out {dir}/r3", ["--steps"]),
    ("train-agent --envs 0 --out {dir}/r4", ["--envs"]),
    ("train-agent --checkpoint-every -5 --out {dir}/r5", ["--checkpoint-every"]),
    ("train --budget 1e25 --out {dir}/r6", ["--budget"]),
    (f"train --budget {10**25} --out {{dir}}/r7", ["--budget"]),
    ("train --budget 0 --out {dir}/r8", ["--budget"]),
    ("train --seed -1 --out {dir}/r9", ["--seed"]),
    ("train --reward-configs fancy --out {dir}/r10", ["fancy", "graded"]),
    ("train --r-step-ask 0.5 --out {dir}/r13", ["--r-step-ask", "<= 0", "0.5"]),
    ("train --r-init-ask nan --out {dir}/r14", ["--r-init-ask", "finite"]),
    ("train --seq-len 5 --out {dir}/r11", ["seq_len (5) must divide", "64"]),
    ("train --seq-len 0 --out {dir}/r12", ["--seq-len"]),
    ("calibrate --policy {cal_empty} --episodes 0", ["--episodes"]),
    ("calibrate --policy {cal_empty} --episodes -1", ["--episodes"]),
    ("calibrate --policy {cal_empty} --split val", ["calibration split", "'val'", "calib", "train-ask"]),
    ("demo --repeats 0 --out {dir}/d1", ["--repeats"]),
    ("demo --repeats -2 --out {dir}/d2", ["--repeats"]),
    ("demo --workers 0 --out {dir}/d3", ["--workers"]),
    ("demo --episodes 0 --out {dir}/d4", ["--episodes"]),
    ("sweep --workers 0 --out {dir}/s1", ["--workers"]),
    ("sweep --repeats 0 --out {dir}/s2", ["--repeats"]),
    ("sweep --grid huge --out {dir}/s3", ["huge", "paper"]),
    ("evaluate --helper nh --p nan", ["--p"]),
    ("evaluate --helper nh --p 1.5", ["--p"]),
    ("evaluate --helper mc --eps -0.1", ["--eps"]),
    ("evaluate --episodes 0", ["--episodes"]),
    ("evaluate --repeats 0", ["--repeats"]),
    ("evaluate --envs 0", ["--envs"]),
    ("evaluate --seed -1", ["--seed"]),
    ("evaluate --budget -1", ["--budget"]),
    ("evaluate --helper ask4help --max-help 1.5", ["--max-help"]),
    ("evaluate --helper ask4help --max-help 0.1 --max-help-rule median", ["--max-help-rule 'median'", "bound"]),
    (
        "evaluate --helper ask4help --max-help 0.1 --max-help-rule estimate --confidence 0.9",
        ["--confidence goes with --max-help-rule bound"],
    ),
    (
        "evaluate --helper ask4help --target-success 0.9 --max-help-rule bound",
        ["--max-help-rule goes with --max-help"],
    ),
    ("evaluate --helper ask4help --max-help 0.001", ["upper bound of at most 0.001", "--max-help-rule estimate"]),
    ("sweep --out {dir}/s4 --max-help-rule median", ["--max-help-rule 'median'"]),
    ("evaluate --helper ask4help --reward-config 30", ["--reward-config 30", "0..29"]),
    ("evaluate --expert corrupted --expert-eps 2", ["--expert-eps"]),
    ("train-success-predictor --out {dir}/sp.safetensors --episodes 1", ["--episodes"]),
    # output paths, refused before any work
    ("train-agent --out {file}", ["is a file", "directory"]),
    ("train-agent --out {file}/run", ["a_file.txt is a file"]),
    ("train-agent --out ''", ["--out", "is empty"]),
    ("train-agent --out /proc/ask4help-run", ["cannot create"]),
    ("train --out {file}", ["is a file"]),
    ("sweep --out {file}", ["is a file"]),
    ("sweep --out {file}/sub", ["is a file"]),
    ("demo --out /proc/ask4help-demo", ["cannot create"]),
    ("demo --out ''", ["--out", "is empty"]),
    ("train --resume ''", ["--resume", "is empty"]),
    ("evaluate --agent ''", ["--agent", "is empty"]),
    ("report ''", ["is empty"]),
    ("calibrate --policy /proc/ask4help.safetensors", ["cannot write into /proc"]),
    ("train-success-predictor --out {dir}", ["is a directory"]),
    ("train-success-predictor --out {dir}/missing/sp.safetensors", ["does not exist"]),
    ("train-success-predictor --out /proc/sp.safetensors", ["cannot write into /proc"]),
    ("train-agent --resume {dir}/no-such-run", ["no such run directory"]),
    ("train-agent --resume {file}", ["no such run directory"]),
    ("train --resume {dir}", ["not a run directory"]),
    # files: checkpoints
    ("evaluate --helper none --agent {fifo}", ["not a regular file"]),
    ("evaluate --helper none --agent {agent_gru_neg}", ["model_config.hidden_size", "greater than 0"]),
    ("evaluate --helper none --agent {agent_gru_str}", ["model_config.hidden_size", "valid integer"]),
    ("evaluate --helper none --agent {agent_mc_list}", ["model_config", "object"]),
    ("evaluate --helper none --agent {agent_nan}", ["NaN or Inf"]),
    ("evaluate --helper none --agent {agent_inf}", ["NaN or Inf"]),
    ("evaluate --helper none --agent {agent_steps}", ["steps", "greater than or equal to 0"]),
    ("evaluate --helper ask4help --reward-config 0 --policy {fifo}", ["not a regular file"]),
    (
        "evaluate --helper ask4help --reward-config 0 --policy {policy_gru_neg}",
        ["model_config.help_setup.policy.gru_size", "greater than 0"],
    ),
    (
        "evaluate --helper ask4help --reward-config 0 --policy {policy_gru_str}",
        ["model_config.help_setup.policy.gru_size", "valid integer"],
    ),
    (
        "evaluate --helper ask4help --reward-config 0 --policy {policy_no_costs}",
        ["model_config.help_setup.rewards.fail_costs", "at least 1"],
    ),
    (
        "evaluate --helper ask4help --reward-config 0 --policy {policy_neg_cost}",
        ["model_config.help_setup.rewards.fail_costs.0", "greater than 0"],
    ),
    ("evaluate --helper ask4help --reward-config 0 --policy {policy_mc_list}", ["model_config", "object"]),
    (
        "evaluate --helper ask4help --reward-config 0 --policy {policy_task}",
        ["help_setup.task 'objectnav-tiny'", "'objectnav'"],
    ),
    ("evaluate --helper ask4help --reward-config 0 --policy {policy_budget}", ["loop.budget"]),
    ("evaluate --helper ask4help --reward-config 0 --policy {policy_nan}", ["NaN or Inf"]),
    ("train --agent {fifo} --out {dir}/t1", ["not a regular file"]),
    ("train-success-predictor --agent {agent_nan} --out {dir}/sp2.safetensors", ["NaN or Inf"]),
    # files: calibration beside a policy
    ("evaluate --helper ask4help --max-help 0.1 --policy {cal_empty}", ["calibration", "split", "Field required"]),
    ("evaluate --helper ask4help --max-help 0.1 --policy {cal_str}", ["calibration", "object"]),
    ("evaluate --helper ask4help --max-help 0.1 --policy {cal_no_configs}", ["calibration", "split"]),
    (
        "evaluate --helper ask4help --max-help 0.1 --policy {cal_bad_row}",
        ["calibration", "configs.3.expert_proportion", "less than or equal to 1"],
    ),
    ("evaluate --helper ask4help --max-help 0.1 --policy {cal_not_json}", ["calibration", "not valid JSON"]),
    ("evaluate --helper ask4help --max-help 0.1 --policy {cal_range}", ["reward_config 99", "0..29"]),
    ("evaluate --helper ask4help --target-success 0.9 --selection greedy", ["--selection", "'greedy'", "held-out"]),
    ("evaluate --helper ask4help --reward-config 1 --selection bound", ["--selection goes with --max-help"]),
    ("sweep --selection greedy --out {dir}/sw", ["--selection", "'greedy'", "held-out"]),
    ("calibrate --policy {dir}/p.safetensors --threshold 1.5", ["--threshold must be", "strictly between 0 and 1"]),
    # files: results.json
    ("report {res_int}", ["results.json", "object"]),
    ("report {res_list}", ["results.json", "object"]),
    ("report {res_no_points}", ["points", "at least 1"]),
    ("report {res_bad_point}", ["points.0", "Field required"]),
    ("report {res_missing}", ["no results.json"]),
    ("report {file}", ["no results.json"]),
    # human serve / human report / replay
    ("human serve --port 0", ["--port"]),
    ("human serve --port 70000", ["--port"]),
    ("human serve --step-delay -1", ["--step-delay"]),
    ("human serve --episodes 0", ["--episodes"]),
    ("human serve --db ''", ["--db", "is empty"]),
    ("human serve --db {dir}", ["--db", "is a directory"]),
    ("human serve --db {dir}/missing/trials.sqlite", ["does not exist"]),
    ("human serve --host ''", ["--host is empty"]),
    ("human serve --db {dir}/t.sqlite --reward-config 30", ["--reward-config 30", "0..29"]),
    ("human serve --db {dir}/t.sqlite --reward-config 1 --max-help 0.1", ["not --reward-config and --max-help"]),
    ("human serve --db {dir}/t.sqlite --participants {dir}/missing.txt", ["--participants", "no such file"]),
    ("human serve --db {dir}/t.sqlite --participants {file}", ["line 1", "3 fields", "'NAME TOKEN'"]),
    ("human serve --db {dir}/t.sqlite --participants {dir}", ["--participants", "no such file"]),
    ("human serve --db {dir}/t.sqlite --participants {file} --new-participants 2", ["not both"]),
    ("human serve --db {dir}/t.sqlite --new-participants 0", ["--new-participants"]),
    ("human serve --db {dir}/t.sqlite --split nope --reward-config 1", ["unknown objectnav split 'nope'"]),
    ("human report --db {dir}/missing.sqlite", ["no such trials database"]),
    ("human report --db {file}", ["not an ask4help trials database"]),
    ("human report --db ''", ["--db", "is empty"]),
    ("replay --out ''", ["--out", "is empty"]),
    ("replay --out {file}", ["is a file"]),
    ("replay --episodes 0 --out {dir}/rp", ["--episodes"]),
    ("replay --helper nope --out {dir}/rp", ["unknown helper 'nope'"]),
    ("replay --helper nh --out {dir}/rp", ["--helper nh needs --p"]),
    ("replay --helper none --reward-config 3 --out {dir}/rp", ["are for --helper ask4help"]),
    ("replay --max-help 0.1 --max-help-rule median --out {dir}/rp", ["--max-help-rule 'median'"]),
    (
        "human serve --db {dir}/t.sqlite --max-help 0.1 --max-help-rule estimate --confidence 0.9",
        ["--confidence goes with --max-help-rule bound"],
    ),
]


def _argv(line: str, files: dict[str, Path]) -> list[str]:
    import shlex

    return [a.format(**files) for a in shlex.split(line)]


@pytest.mark.parametrize("line,words", CASES, ids=[c[0][:70] for c in CASES])
def test_bad_input_is_one_error_line(line, words, files, run_cli):
    before = {p: p.read_bytes() for p in files["dir"].rglob("*") if p.is_file() and not p.is_fifo()}
    code, out, err = run_cli(*_argv(line, files))
    lines = err.strip().splitlines()
    assert code == 2, (line, code, err)
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err + out, (line, err)
    for w in words:
        assert w in lines[0], (line, w, lines[0])
    after = {p: p.read_bytes() for p in before if p.exists()}
    assert after == before, f"{line}: a file was lost or changed"


def test_sweep_with_a_bad_output_does_no_work(files, run_cli, monkeypatch):
    """The output is checked before the sweep starts: the evaluation is never entered."""
    import ask4help.cli.sweep as sweep_cli
    import ask4help.evaluation.sweep_inputs as sweep_inputs

    def must_not_run(*a, **k):
        raise AssertionError("the sweep ran before its output was checked")

    monkeypatch.setattr(sweep_cli, "run_sweep", must_not_run)
    monkeypatch.setattr(sweep_inputs, "load_agent_or_default", must_not_run)
    for line in ("sweep --out {file}", "demo --out {file}/x", "demo --out /proc/x"):
        code, _, err = run_cli(*_argv(line, files))
        assert code == 2 and err.startswith("error:") and len(err.strip().splitlines()) == 1, (line, err)


def test_a_full_disk_is_one_error_line_and_keeps_the_old_file(tmp_path, run_cli, monkeypatch):
    """ENOSPC while writing a report: one line, exit 2, the previous report intact (atomic writes)."""
    import errno
    import shutil as sh

    import ask4help.checkpoint as ck

    out = tmp_path / "sweep"
    sh.copytree(Path(__file__).parents[1] / "docs" / "results", out)
    before = (out / "report.md").read_bytes()
    real_fdopen = os.fdopen

    def full_disk(fd, *a, **k):
        f = real_fdopen(fd, *a, **k)

        class Full:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, data):
                raise OSError(errno.ENOSPC, "No space left on device")

            def flush(self):
                pass

            def fileno(self):
                return f.fileno()

        return Full()

    monkeypatch.setattr(ck.os, "fdopen", full_disk)
    code, _, err = run_cli("report", str(out))
    monkeypatch.undo()
    assert code == 2 and err.strip() == "error: No space left on device", err
    assert (out / "report.md").read_bytes() == before
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "a temporary file was left behind"

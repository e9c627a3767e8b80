"""Safe checkpoints: round trip, atomic save, and a one-line CheckpointError for every bad file."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest
import torch
from gymnasium import spaces
from safetensors.torch import save_file

import ask4help
from ask4help import checkpoint as ck
from ask4help.checkpoint import load_checkpoint, observation_spec, read_checkpoint_meta, save_checkpoint
from ask4help.errors import CheckpointError

SPACE = spaces.Dict({"image": spaces.Box(0, 255, (7, 7, 3), np.uint8), "goal": spaces.Discrete(6)})


def _tensors():
    g = torch.Generator().manual_seed(0)
    w = torch.randn(4, 3, generator=g)
    return {
        "layer.weight": w,
        "layer.tied": w,  # shared storage is fine
        "counts": torch.arange(5, dtype=torch.int64),
        "mask": torch.tensor([True, False]),
        "img": torch.randint(0, 255, (2, 2), dtype=torch.uint8, generator=g),
        "half": torch.randn(3, generator=g).to(torch.bfloat16),
        "scalar": torch.tensor(3.5),
    }


def _meta(**over):
    m = {
        "kind": "agent",
        "task": "objectnav",
        "observation_spec": observation_spec(SPACE),
        "model_config": {"hidden": 32, "layers": (1, 2)},
        "steps": 1234,
        "command": "ask4help x",
        "extra": {"note": "hi"},
    }
    m.update(over)
    return m


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "agent.safetensors"
    save_checkpoint(path, _tensors(), _meta())
    return path


def _error(path, **kw) -> str:
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path, **kw)
    msg = str(e.value)
    assert "\n" not in msg and msg
    return msg


def test_round_trip_identical_tensors_and_meta(good):
    sd, meta = load_checkpoint(
        good, expect_kind="agent", expect_task="objectnav", expect_observation_spec=observation_spec(SPACE)
    )
    ref = _tensors()
    assert set(sd) == set(ref)
    for k, v in ref.items():
        assert sd[k].dtype == v.dtype and torch.equal(sd[k], v), k
    assert meta["format_version"] == ck.FORMAT_VERSION
    assert meta["package_version"] == ask4help.__version__
    assert meta["kind"] == "agent" and meta["task"] == "objectnav" and meta["steps"] == 1234
    assert meta["model_config"] == {"hidden": 32, "layers": [1, 2]}
    assert meta["command"] == "ask4help x" and meta["extra"] == {"note": "hi"}
    assert meta["observation_spec"]["goal"] == {"type": "Discrete", "n": 6}
    assert read_checkpoint_meta(good) == meta


def test_unknown_meta_keys_go_to_extra_and_kind_is_required(tmp_path):
    meta = save_checkpoint(
        tmp_path / "a.safetensors", {"x": torch.ones(1)}, {"kind": "ask4help-policy", "reward_config": 3}
    )
    assert meta["extra"] == {"reward_config": 3} and meta["task"] is None
    assert meta["command"]  # defaults to this process's command line
    with pytest.raises(ValueError, match="kind"):
        save_checkpoint(tmp_path / "b.safetensors", {"x": torch.ones(1)}, {"task": "t"})


def test_missing_file(tmp_path):
    assert "not found" in _error(tmp_path / "nope.safetensors")
    assert "directory" in _error(tmp_path)


def test_truncated_file(good):
    data = good.read_bytes()
    good.write_bytes(data[: len(data) - 10])  # tensor data cut short
    assert "truncated" in _error(good)
    good.write_bytes(data[:40])  # header cut short
    assert "truncated" in _error(good)


def test_corrupt_file(good):
    data = bytearray(good.read_bytes())
    data[8:20] = b"{\x00\xff garbage!"  # header bytes overwritten
    good.write_bytes(bytes(data))
    assert "corrupt" in _error(good)


def test_not_a_safetensors_file(tmp_path):
    p = tmp_path / "model.safetensors"
    p.write_text("this is not a checkpoint at all, just text\n")
    assert "not a safetensors" in _error(p)
    p.write_bytes(b"abc")
    assert "not a safetensors" in _error(p)


def test_safetensors_without_our_metadata(tmp_path):
    p = tmp_path / "foreign.safetensors"
    save_file({"w": torch.ones(2)}, str(p))
    assert "not an ask4help checkpoint" in _error(p)
    save_file({"w": torch.ones(2)}, str(p), metadata={"ask4help": "{not json"})
    assert "not JSON" in _error(p)
    save_file({"w": torch.ones(2)}, str(p), metadata={"ask4help": json.dumps({"kind": "agent", "format_version": 99})})
    assert "format_version 99" in _error(p)


def test_kind_task_and_spec_mismatch_name_expected_and_found(good):
    msg = _error(good, expect_kind="ask4help-policy")
    assert "'agent'" in msg and "'ask4help-policy'" in msg
    msg = _error(good, expect_task="pointnav")
    assert "'objectnav'" in msg and "'pointnav'" in msg
    other = observation_spec(
        spaces.Dict({"image": spaces.Box(0, 255, (5, 5, 3), np.uint8), "goal": spaces.Discrete(6)})
    )
    msg = _error(good, expect_observation_spec=other)
    assert "image.shape" in msg and "[5, 5, 3]" in msg and "[7, 7, 3]" in msg
    msg = _error(good, expect_observation_spec={**other, "depth": {"type": "Box"}})
    assert "depth: missing in checkpoint" in msg


def test_save_is_atomic(good, monkeypatch):
    before = good.read_bytes()

    def crash(src, dst):
        raise OSError("disk died")

    monkeypatch.setattr(ck.os, "replace", crash)
    with pytest.raises(OSError):
        save_checkpoint(good, {"w": torch.zeros(3)}, _meta(steps=99))
    monkeypatch.undo()
    assert good.read_bytes() == before  # the previous checkpoint survives
    assert os.listdir(good.parent) == [good.name]  # no temp file left behind
    save_checkpoint(good, {"w": torch.zeros(3)}, _meta(steps=99))
    sd, meta = load_checkpoint(good)
    assert meta["steps"] == 99 and list(sd) == ["w"]


def test_the_default_command_holds_no_path_of_the_program(tmp_path, monkeypatch):
    """A checkpoint records the command that wrote it, without this machine's path of the program."""
    from ask4help.checkpoint import process_command

    monkeypatch.setattr(sys, "argv", ["/some/venv/lib/ask4help/__main__.py", "improve", "--rounds", "3"])
    assert process_command() == "ask4help improve --rounds 3"
    meta = save_checkpoint(tmp_path / "a.safetensors", {"x": torch.ones(1)}, {"kind": "agent"})
    assert meta["command"] == "ask4help improve --rounds 3"
    monkeypatch.setattr(sys, "argv", ["/home/me/ask4help/benchmarks/finetune_grid.py", "--seed", "1"])
    assert process_command() == "finetune_grid.py --seed 1"

"""The versioned val/test episode lists of every built-in task (``envs/episode_lists.py``): each
committed file carries the hash of the default config, so it is the list that loads (a stale hash
silently regenerated ObjectNav's lists on every load), and regenerates to the same text."""

from __future__ import annotations

import importlib
import json

import pytest

from ask4help.config import ObjectNav3DConfig, ObjectNavConfig, RearrangementConfig, config_hash

TASKS = (("objectnav", ObjectNavConfig), ("rearrangement", RearrangementConfig), ("objectnav3d", ObjectNav3DConfig))


@pytest.mark.parametrize("task,config", TASKS, ids=[t for t, _ in TASKS])
def test_committed_lists_carry_the_default_config_hash_and_load_from_file(task, config):
    module = importlib.import_module(f"ask4help.envs.{task}.episodes")
    for split in module.LISTS.splits:
        data = json.loads(module.LISTS.path(split).read_text())
        assert data["split"] == split and data["config_hash"] == config_hash(config()), f"{task}/{split}.json is stale"
    # the list is read from its file, never generated, under the default config
    generated = []
    lists = type(module.LISTS)(
        module.LISTS.folder,
        module.LISTS.splits,
        lambda split, cfg: generated.append(split) or [],
        module.LISTS.episode_type,
        config(),
    )
    assert len(lists.load("val", config())) == 300 and generated == []
    assert lists.load("train-ask", config()) == [] and generated == ["train-ask"]


@pytest.mark.parametrize("task", ["objectnav", "rearrangement"])  # objectnav3d's houses take ~1 s each: its own test
def test_lists_regenerate_to_the_committed_text(task):
    module = importlib.import_module(f"ask4help.envs.{task}.episodes")
    for split in module.LISTS.splits:
        assert module.LISTS.path(split).read_text() == module.episode_file(split), f"{task}/{split}.json is stale"


def test_whether_a_split_is_fixed_is_known_without_generating_its_list(monkeypatch):
    """ObjectNav generates its training splits' lists (seconds each): asking whether a split has
    fixed episodes builds none; a world whose training splits are drawn says so as before."""
    from ask4help.tasks import get_task, kit

    def generated(*args):
        raise AssertionError(f"a list was built: {args[2]}")

    objectnav, rearrangement = get_task("objectnav"), get_task("rearrangement")
    monkeypatch.setattr(kit, "_episodes", generated)
    assert all(objectnav.has_fixed_episodes(s) for s in objectnav.splits)
    monkeypatch.undo()
    assert not rearrangement.has_fixed_episodes("train-ask") and rearrangement.has_fixed_episodes("val")

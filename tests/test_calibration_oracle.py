"""``calibrate --oracle``: the takeover oracle traced on the calibration's own train-ask episodes, so a
policy's calibrated curve can be compared with the best takeover helper before val is seen (issue 16)."""

from __future__ import annotations

import json
import shutil

from ask4help.evaluation.calibration import largest_success_gap, load_calibration, oracle_ratios, spread_configs
from ask4help.shipped import shipped_checkpoint
from ask4help.tasks import get_task


def test_oracle_ratios_and_gaps_on_a_constructed_calibration():
    cal = {
        "configs": [
            {"reward_config": 0, "success": 0.5, "expert_proportion": 0.01},
            {"reward_config": 1, "success": 0.62, "expert_proportion": 0.04},
            {"reward_config": 2, "success": 0.93, "expert_proportion": 0.08},
            {"reward_config": 3, "success": 0.95, "expert_proportion": 0.12},
        ],
        "oracle": [
            {"success": 0.5, "expert_proportion": 0.0},
            {"success": 0.7, "expert_proportion": 0.01},
            {"success": 0.9, "expert_proportion": 0.04},
            {"success": 1.0, "expert_proportion": 0.06},
        ],
    }
    rows = {r["success"]: r for r in oracle_ratios(cal, levels=(0.6, 0.7, 0.9, 0.95, 0.99))}
    assert rows[0.6]["ask4help"] == 0.04 and rows[0.6]["oracle"] == 0.01 and abs(rows[0.6]["ratio"] - 4.0) < 1e-12
    assert rows[0.7]["ask4help"] == 0.08 and rows[0.7]["ratio"] == 8.0
    assert rows[0.9]["ask4help"] == 0.08 and rows[0.9]["oracle"] == 0.04 and rows[0.9]["ratio"] == 2.0
    assert rows[0.95]["ask4help"] == 0.12 and rows[0.95]["oracle"] == 0.06
    assert rows[0.99]["ask4help"] is None and rows[0.99]["ratio"] is None  # never reached: no ratio
    assert largest_success_gap(cal) == (0.62, 0.93)
    assert oracle_ratios({"configs": cal["configs"]})[0]["ratio"] is None  # no oracle traced


def test_spread_configs_takes_the_frontier_by_success_level_then_fills_by_help():
    def row(i, success, ep):
        return {"reward_config": i, "success": success, "expert_proportion": ep}

    # 0-2 and 5: the frontier (success 0.3, 0.6, 0.9, 1.0); 3 is beaten by 2; 4 repeats 1's point
    cal = {
        "configs": [
            row(0, 0.3, 0.0),
            row(1, 0.6, 0.05),
            row(2, 0.9, 0.1),
            row(3, 0.8, 0.2),
            row(4, 0.6, 0.05),
            row(5, 1.0, 0.5),
            row(6, 0.95, 0.6),
        ]
    }
    assert spread_configs(cal, 2) == (0, 5)  # the least and the most success on the frontier
    assert spread_configs(cal, 3) == (0, 1, 5)  # 0.65 is nearest to 1's 0.6 (2's 0.9 is further)
    assert spread_configs(cal, 4) == (0, 1, 2, 5)  # the whole frontier, duplicate 4 left out
    # more than the frontier: the rest (3, 4, 6) are added evenly by calibrated help
    assert spread_configs(cal, 5) == (0, 1, 2, 4, 5)
    assert spread_configs(cal, 7) == (0, 1, 2, 3, 4, 5, 6)
    assert spread_configs(cal, 8) == (0, 1, 2, 3, 4, 5, 6)  # no more than there are


def test_calibrate_with_oracle_stores_and_prints_the_frontier(tmp_path, run_cli):
    policy = tmp_path / "policy.safetensors"
    shutil.copy(shipped_checkpoint("ask4help_objectnav.safetensors"), policy)
    code, stdout, stderr = run_cli("calibrate", "--policy", str(policy), "--episodes", "4", "--oracle")
    assert code == 0, stderr
    cal = load_calibration(policy, 30)  # the file passes its schema with the oracle rows
    oracle = cal["oracle"]
    assert len(oracle) == 21
    succ = [r["success"] for r in oracle]
    help_ = [r["expert_proportion"] for r in oracle]
    assert succ == sorted(succ) and help_ == sorted(help_)  # each point rescues more failures, at more help
    assert oracle[0]["expert_proportion"] == 0.0 and succ[-1] == 1.0  # the expert finishes every episode
    assert "Ask4Help / oracle" in stdout and "largest success gap" in stdout
    assert "30/30" in stderr and "oracle traces" in stderr and "4/4" in stderr  # the progress bars, finished
    # a corrupted oracle row is refused with the field named
    data = json.loads(policy.with_name("policy.calibration.json").read_text())
    data["oracle"][3]["success"] = 1.7
    policy.with_name("policy.calibration.json").write_text(json.dumps(data))
    code, _, stderr = run_cli(
        "evaluate", "--policy", str(policy), "--helper", "ask4help", "--max-help", "0.1", "--episodes", "2"
    )
    assert code != 0 and "oracle" in stderr and len(stderr.strip().splitlines()) == 1


def test_shipped_calibrations_fit_their_schema_and_their_weights():
    """Every shipped calibration parses, and one that records weights checksums (``calibrate``
    since 2026-12-19) was measured with the shipped policy and the task's shipped agent."""
    from ask4help.agents.base import weights_checksum
    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.help.loading import load_agent_or_default, load_policy_or_default
    from ask4help.shipped import shipped_dir

    files = sorted(shipped_dir().glob("*.calibration.json"))
    assert len(files) >= 5
    checked = 0
    for f in files:
        policy = f.with_name(f.name.removesuffix(".calibration.json") + ".safetensors")
        cal = load_calibration(policy)
        assert cal is not None and cal["split"] in ("calib", "train-ask"), f.name
        if "policy_checksum" in cal and "success_predictor_checksum" not in cal:
            task = read_checkpoint_meta(policy)["task"]
            agent = load_agent_or_default(get_task(task), None)[0]
            net = load_policy_or_default(get_task(task), policy, agent, None)[0]
            assert cal["policy_checksum"] == weights_checksum(net), f.name
            assert cal["agent_checksum"] == weights_checksum(agent), f.name
            checked += 1
    assert checked >= 1  # the 3D policy's, at least

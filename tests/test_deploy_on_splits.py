"""``sweep --deploy-on SPLIT``: the deployment rows (``--max-help`` / ``--target-success``, chosen on
train-ask) measured on another split too, shown beside the sweep's own in the report (issue 16)."""

from __future__ import annotations

import json


def test_sweep_measures_the_deployment_rows_on_test_too(tmp_path, run_cli):
    out = tmp_path / "sweep"
    code, stdout, err = run_cli(
        "sweep", "--out", str(out), "--grid", "reduced", "--episodes", "4", "--repeats", "1", "--deploy-on", "test"
    )
    assert code == 0, err
    results = json.loads((out / "results.json").read_text())
    here, other = results["deploy"], results["deploy_other"]
    assert [r["method"] for r in here] == [r["method"] for r in other]  # every target, on both splits
    assert [r["param"] for r in here] == [r["param"] for r in other]  # the same configuration (chosen on train-ask)
    assert {r["split"] for r in other} == {"test"} and all("split" not in r for r in here)
    assert any(r["method"].startswith("--target-success") for r in other)
    assert results["run"]["sweep"]["deploy_splits"] == ["test"]
    # test episodes, not val's: the same configuration measures differently on the two splits
    assert any(
        a["success"] != b["success"] or a["expert_proportion"] != b["expert_proportion"] for a, b in zip(here, other)
    )
    # the test rows are not points of the val curve
    assert all(p.get("split") is None for p in results["points"])
    report = (out / "report.md").read_text()
    assert "## Deployment by target on test" in report
    assert "success on test | EP on test |" in report
    assert any(line.startswith("- --target-success 0.9 on test:") for line in report.splitlines())
    assert "test" in (out / "results.csv").read_text().splitlines()[-1]
    # `ask4help report` re-renders the same report from results.json
    before = report
    (out / "report.md").unlink()
    code, _, err = run_cli("report", str(out))
    assert code == 0, err
    assert (out / "report.md").read_text() == before


def test_deploy_on_refuses_an_unknown_or_the_same_split(tmp_path, run_cli):
    code, _, err = run_cli("sweep", "--out", str(tmp_path / "a"), "--deploy-on", "tset", "--episodes", "2")
    assert code != 0 and "--deploy-on" in err and "test" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("sweep", "--out", str(tmp_path / "b"), "--deploy-on", "val", "--episodes", "2")
    assert code != 0 and "--split" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()

import json


def test_evaluate_expert_json(run_cli):
    code, out, err = run_cli("evaluate", "--task", "objectnav", "--split", "val", "--helper", "expert", "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["success"] == 1.0 and data["spl"] == 1.0 and data["episodes"] == 300
    assert {"success", "spl", "episode_length", "episodes"} <= data.keys()


def test_evaluate_expert_on_test_split_and_filters(run_cli):
    code, out, _ = run_cli("evaluate", "--split", "test", "--scene", "test-2", "--json")
    data = json.loads(out)
    assert code == 0 and data["success"] == 1.0 and data["episodes"] == 20


def _one_line_error(run_cli, *args, expect):
    code, out, err = run_cli(*args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err
    for word in expect:
        assert word in lines[0]


def test_bad_input_gives_one_line_errors(run_cli):
    _one_line_error(run_cli, "evaluate", "--task", "cooking", expect=["cooking", "objectnav"])
    _one_line_error(run_cli, "evaluate", "--split", "dev", expect=["dev", "val", "test"])
    _one_line_error(run_cli, "evaluate", "--scene", "val-99", expect=["val-99", "val-0"])
    _one_line_error(run_cli, "evaluate", "--category", "pink ball", expect=["pink ball", "red ball"])
    _one_line_error(run_cli, "evaluate", "--helper", "oracle", expect=["oracle", "expert"])
    _one_line_error(run_cli, "evaluate", "--no-such-flag", expect=["--no-such-flag"])


def test_every_command_has_help(run_cli):
    code, out, _ = run_cli("--help")
    assert code == 0 and "evaluate" in out
    code, out, _ = run_cli("evaluate", "--help")
    assert code == 0 and "--split" in out

import json
import re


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


KNOWN_COMMANDS = {
    "train",
    "train-agent",
    "evaluate",
    "sweep",
    "demo",
    "report",
    "calibrate",
    "migrate",
    "train-success-predictor",
}


def _registered_commands():
    """The click commands of the typer app, after every CLI module has registered its own."""
    import typer

    from ask4help.cli.app import _register, app

    _register()
    return typer.main.get_command(app).commands


def _declared(help_text: str) -> set[str]:
    """The names a help page declares in its Options / Arguments / Commands lists: the first column
    of each entry (``  --progress / --no-progress <type>``), split into its words. Description
    text (the command's docstring, wrapped option help) is not counted."""
    names, section = set(), None
    for line in help_text.splitlines():
        if line and not line[0].isspace():
            section = line.rstrip(":") if line.endswith(":") else None
        elif section in ("Options", "Arguments", "Commands") and re.match(r"  \S", line):
            first = re.split(r"\s{2,}", line.strip())[0]
            names.update(w.removesuffix("...") for w in re.split(r"[\s,/]+", first) if w)  # PATHS...: variadic
    return names


def test_every_command_has_help(run_cli):
    """`ask4help --help` lists every registered command, and every command's `--help` exits 0 with a
    usage line naming the command and declares each of its options (both spellings of a flag pair)
    and arguments. The commands are enumerated from the app, so a new one is covered the day it is
    added; the known ones must be among them."""
    commands = _registered_commands()
    assert KNOWN_COMMANDS <= commands.keys(), sorted(commands)
    code, out, err = run_cli("--help")
    assert code == 0, err
    assert out.lstrip().startswith("Usage: ask4help"), out
    assert set(commands) <= _declared(out), out
    for name, command in commands.items():
        code, out, err = run_cli(name, "--help")
        assert code == 0, (name, err)
        usage = out.lstrip().splitlines()[0]
        assert usage.startswith(f"Usage: ask4help {name} "), (name, out)
        declared = _declared(out)
        assert "--help" in declared, (name, out)
        expected = set()
        for param in command.params:
            if getattr(param, "hidden", False):
                continue
            if param.param_type_name == "option":
                expected.update(param.opts, param.secondary_opts)
            else:  # an argument: named in the usage line and in the Arguments list
                assert param.name in usage, (name, param.name, usage)
                expected.add(param.name)
        assert expected <= declared, (name, sorted(expected - declared), out)


def test_evaluate_engine_gives_the_same_numbers_and_refuses_what_it_cannot_run(
    run_cli, engineless_task, seedless_engine_task
):
    args = (
        "evaluate",
        "--helper",
        "nh",
        "--p",
        "0.2",
        "--episodes",
        "24",
        "--envs",
        "5",
        "--agent-noise",
        "episode",
        "--json",
    )
    results = {}
    for engine in ("auto", "batched", "reference"):
        code, out, err = run_cli(*args, "--engine", engine)
        assert code == 0, err
        results[engine] = json.loads(out)
    assert results["auto"] == results["batched"] == results["reference"]
    assert 0 < results["auto"]["expert_proportion"] < 1 and "idle_share_4" in results["auto"]
    _one_line_error(run_cli, "evaluate", "--engine", "fast", expect=["--engine", "fast", "auto, batched, reference"])
    _one_line_error(
        run_cli,
        "evaluate",
        "--engine",
        "batched",
        "--expert",
        "corrupted",
        "--expert-eps",
        "0.2",
        expect=["--engine batched", "--engine reference"],
    )
    _one_line_error(
        run_cli,
        "evaluate",
        "--task",
        engineless_task,
        "--engine",
        "batched",
        expect=[engineless_task, "no batched engine"],
    )
    _one_line_error(
        run_cli,
        "calibrate",
        "--task",
        seedless_engine_task,
        "--policy",
        "x.safetensors",
        "--engine",
        "batched",
        expect=["fixed episodes", "'calib'"],
    )
    # the oracle's needs are checked before the rows are measured, not after
    _one_line_error(
        run_cli,
        "calibrate",
        "--task",
        engineless_task,
        "--policy",
        "x.safetensors",
        "--oracle",
        expect=["get_state()", "oracle"],
    )

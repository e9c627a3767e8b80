"""Who may play on a ``human serve`` page (the participants file, loopback or not, tokens), the
default deployment rule and the start banner; fast: nothing is served."""

from __future__ import annotations

import pytest

from ask4help.errors import Ask4HelpError
from ask4help.human.access import (
    NEW_PARTICIPANTS,
    Participants,
    is_loopback,
    new_participants,
    parse_participants,
    read_participants,
    study_access,
)
from ask4help.human.serving import DEFAULT_TARGET_SUCCESS, banner, deployment_rule

ANN, BOB = "ann-token-0123456789abcdef", "bob_token_ABCDEFGHIJ-0123"


def test_a_participants_file_gives_names_and_tokens():
    text = f"# the study of 23 December\n\nann {ANN}\n  bob\t{BOB}  \n# done\n"
    p = parse_participants(text)
    assert p.entries == (("ann", ANN), ("bob", BOB)) and p.names == ("ann", "bob")
    assert p.who(ANN) == "ann" and p.who(BOB) == "bob"
    assert p.who(ANN[:-1]) is None and p.who(ANN + "x") is None and p.who("") is None and p.who(None) is None
    assert p.who(ANN.upper()) is None  # tokens are case-sensitive
    assert p.links("http://study.lab:8000") == [
        ("ann", f"http://study.lab:8000/#token={ANN}"),
        ("bob", f"http://study.lab:8000/#token={BOB}"),
    ]


@pytest.mark.parametrize(
    "text,words",
    [
        ("", ["no participants", "'NAME TOKEN'"]),
        ("# only a comment\n\n", ["no participants"]),
        (f"ann {ANN} extra\n", ["line 1", "3 fields", "'NAME TOKEN'"]),
        ("ann\n", ["line 1", "1 fields"]),
        (f"\nann {ANN}\nbob\n", ["line 3", "1 fields"]),
        (f"../etc {ANN}\n", ["line 1", "participant id '../etc'"]),
        (f"{'x' * 33} {ANN}\n", ["line 1", "participant id"]),
        ("ann short\n", ["line 1", "the token of ann", "16-128", "5 characters"]),
        (f"ann {'a' * 129}\n", ["line 1", "129 characters"]),
        ("ann tok/en+with=odd/chars\n", ["line 1", "the token of ann"]),
        (f"ann {ANN}\nann {BOB}\n", ["line 2", "participant ann is already on line 1"]),
        (f"ann {ANN}\nbob {ANN}\n", ["line 2", "bob has the same token as line 1"]),
    ],
)
def test_a_bad_participants_file_is_one_line_naming_what_was_expected(text, words):
    with pytest.raises(Ask4HelpError) as e:
        parse_participants(text, "--participants p.txt")
    message = str(e.value)
    assert "\n" not in message and message.startswith("--participants p.txt")
    assert all(w in message for w in words), message
    for token in (ANN, BOB, "short", "a" * 129, "tok/en+with=odd/chars"):
        assert token not in message  # an error never quotes a token


def test_reading_a_participants_file(tmp_path):
    path = tmp_path / "participants.txt"
    path.write_text(f"ann {ANN}\n", encoding="utf-8")
    assert read_participants(path) == Participants((("ann", ANN),), str(path))
    with pytest.raises(Ask4HelpError, match="no such file"):
        read_participants(tmp_path / "missing.txt")
    with pytest.raises(Ask4HelpError, match="no such file"):
        read_participants(tmp_path)
    path.write_bytes(b"ann \xff\xfe\n")
    with pytest.raises(Ask4HelpError, match="UTF-8"):
        read_participants(path)


def test_loopback_addresses():
    for host in ("127.0.0.1", "::1", "[::1]", "localhost", "LOCALHOST", "127.0.0.2"):
        assert is_loopback(host), host
    for host in ("0.0.0.0", "::", "192.168.1.20", "10.0.0.1", "study.lab", "example.org"):
        assert not is_loopback(host), host


def test_tokens_are_needed_beyond_loopback_or_with_a_file(tmp_path):
    path = tmp_path / "participants.txt"
    path.write_text(f"ann {ANN}\nbob {BOB}\n", encoding="utf-8")
    assert study_access("127.0.0.1", None, None) is None  # loopback, no file: an id, as before
    assert study_access("localhost", path, None).names == ("ann", "bob")  # a file: tokens on loopback too
    assert study_access("0.0.0.0", path, None).who(BOB) == "bob"
    made = study_access("0.0.0.0", None, None)
    assert made.names == tuple(f"p{i + 1}" for i in range(NEW_PARTICIPANTS)) and made.source is None
    assert study_access("127.0.0.1", None, 2).names == ("p1", "p2")
    with pytest.raises(Ask4HelpError, match="not both"):
        study_access("0.0.0.0", path, 3)


def test_made_tokens_are_fresh_unique_and_valid():
    a, b = new_participants(5), new_participants(5)
    tokens = [t for _, t in a.entries + b.entries]
    assert len(set(tokens)) == 10 and all(len(t) >= 32 for t in tokens)
    text = "\n".join(f"{n} {t}" for n, t in a.entries)
    assert parse_participants(text).entries == a.entries  # a made list saved as a file reads back
    with pytest.raises(Ask4HelpError):
        new_participants(0)


def test_the_default_deployment_rule_is_target_success_0_9():
    rule = deployment_rule(None, None, None, None)
    assert rule.default and rule.target_success == DEFAULT_TARGET_SUCCESS == 0.9 and rule.confidence == 0.9
    assert rule.reward_config is None and rule.max_help is None
    assert "--target-success 0.9 at confidence 0.9" in rule.describe() and "the default" in rule.describe()
    assert deployment_rule(None, None, None, 0.95).confidence == 0.95
    given = deployment_rule(None, None, 0.8, None)
    assert not given.default and given.target_success == 0.8 and "default" not in given.describe()
    bound = "--max-help 0.2 (its upper confidence bound, at confidence 0.9)"  # the default rule and confidence
    assert (
        deployment_rule(None, 0.2, None, None).describe() == bound == deployment_rule(None, 0.2, None, 0.9).describe()
    )
    assert deployment_rule(None, 0.2, None, 0.95).describe() == bound.replace("0.9)", "0.95)")
    assert deployment_rule(None, 0.2, None, None, "estimate").describe() == (
        "--max-help 0.2 --max-help-rule estimate (the calibration's point estimate)"
    )
    assert deployment_rule(22, None, None, None).describe() == "--reward-config 22"
    assert deployment_rule(22, None, None, None).target_success is None
    assert deployment_rule(22, 0.1, None, None).max_help == 0.1  # conflicts are load_ask4help's to refuse


def test_the_banner_says_the_rule_and_who_may_play():
    rule = deployment_rule(None, None, None, None)
    open_lines = banner("http://127.0.0.1:8000", "127.0.0.1", rule, 17, "12 objectnav/val", "t.sqlite", None)
    text = "\n".join(open_lines)
    assert open_lines[0].startswith("serving http://127.0.0.1:8000")
    assert "deployment rule: --target-success 0.9 at confidence 0.9 (the default" in text
    assert "reward configuration 17" in text and "any participant id" in text and "TLS" not in text
    made = new_participants(3)
    lines = banner("http://study.lab:8000", "0.0.0.0", rule, 17, "12 objectnav/val", "t.sqlite", made)
    for name, token in made.entries:
        assert f"  {name}  http://study.lab:8000/#token={token}" in lines
    assert any("TLS-terminating proxy" in line for line in lines)
    from_file = Participants((("ann", ANN), ("bob", BOB)), "participants.txt")
    lines = banner(
        "http://127.0.0.1:8000",
        "127.0.0.1",
        deployment_rule(5, None, None, None),
        5,
        "2 objectnav/val",
        "t.sqlite",
        from_file,
    )
    text = "\n".join(lines)
    assert "deployment rule: --reward-config 5" in text and "default" not in text.split("\n")[1]
    assert "participants.txt (ann, bob)" in text and "#token=TOKEN" in text
    assert ANN not in text and BOB not in text  # a file's tokens are in the file, not printed again


def test_serve_starts_with_the_default_rule_and_prints_links_beyond_loopback(tmp_path, run_cli, monkeypatch):
    """``human serve`` with no rule deploys --target-success 0.9 (the shipped calibration's pick) and
    says so; on 0.0.0.0 it makes participants' tokens and prints their links. uvicorn is replaced:
    nothing is served, the app it would serve is kept."""
    import uvicorn

    from ask4help.evaluation.deploy import DeploymentRule, load_ask4help
    from ask4help.help.loading import ModelFiles
    from ask4help.tasks import get_task

    served = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: served.update(app=app, **kw))
    code, out, err = run_cli(
        "human",
        "serve",
        "--db",
        str(tmp_path / "t.sqlite"),
        "--host",
        "0.0.0.0",
        "--new-participants",
        "3",
        "--episodes",
        "1",
    )
    assert code == 0, err
    expected = load_ask4help(get_task("objectnav"), ModelFiles(), DeploymentRule(target_success=0.9, confidence=0.9))[
        "reward_config"
    ]
    lines = out.splitlines()
    assert lines[1] == (
        "deployment rule: --target-success 0.9 at confidence 0.9 (the default: none of "
        f"--reward-config, --max-help and --target-success was given): reward configuration {expected}"
    )
    server = served["app"].state.server
    assert server.study.reward_config == expected and served["host"] == "0.0.0.0"
    assert served["access_log"] is False  # request lines (with ?token=) are never logged
    assert server.participants.names == ("p1", "p2", "p3")
    for name, token in server.participants.entries:
        assert any(line.startswith(f"  {name}  http://") and line.endswith(f":8000/#token={token}") for line in lines)
    code, out, err = run_cli("human", "serve", "--db", str(tmp_path / "t.sqlite"), "--episodes", "1")
    assert code == 0, err
    assert served["app"].state.server.participants is None and "any participant id" in out and "#token" not in out

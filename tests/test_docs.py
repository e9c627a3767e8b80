"""Docs that cannot go stale: the site builds strict, every ``ask4help`` command a code block of the
README or the docs names exists with the flags it names, and the blocks marked
``<!-- docs-test: run -->`` (the README quickstart, the tutorial) run, at tiny size.

Tiny size: ``--task objectnav`` becomes ``objectnav-tiny`` with an agent trained here for a few
hundred frames, and the flags that set how much work a command does (``--steps``, ``--episodes``,
``--repeats``, ``--envs``) are set small; everything else in the block runs as written.
"""

from __future__ import annotations

import os
import re
import runpy
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RUN_MARKER = "<!-- docs-test: run -->"


def _hook():
    sys.path.insert(0, str(DOCS / "_hooks"))
    try:
        import cli_reference
    finally:
        sys.path.remove(str(DOCS / "_hooks"))
    return cli_reference


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted(p for p in DOCS.rglob("*.md") if "_hooks" not in p.parts)]


def shell_blocks(path: Path) -> list[tuple[int, bool, list[str]]]:
    """(first line number, marked to run, lines) of every bash/sh fenced block of a Markdown file.
    Indented blocks (in lists) count; an untagged fence counts when a line starts with ``ask4help``."""
    out, lines = [], path.read_text().splitlines()
    i = 0
    while i < len(lines):
        fence = lines[i].strip()
        if fence.startswith("```"):
            lang, start, body = fence[3:].strip(), i, []
            i += 1
            while i < len(lines) and lines[i].strip() != "```":
                body.append(lines[i].strip())
                i += 1
            marked = start > 0 and lines[start - 1].strip() == RUN_MARKER
            if lang in ("bash", "sh", "console") or (not lang and any(b.startswith("ask4help ") for b in body)):
                out.append((start + 1, marked, body))
        i += 1
    return out


def commands(lines: list[str]) -> list[str]:
    """The block's command lines, backslash continuations joined, shell variables expanded."""
    joined, cur = [], ""
    for line in lines:
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        joined.append(cur + line)
        cur = ""
    env, out = {}, []
    for line in joined:
        m = re.match(r"^([A-Z_][A-Z0-9_]*)=(.*)$", line)
        if m:
            env[m.group(1)] = " ".join(shlex.split(m.group(2), comments=True))
            continue
        for name, value in env.items():
            line = line.replace(f"${name}", value)
        if line.strip():
            out.append(line)
    return out


def ask4help_argv(line: str) -> list[str] | None:
    """The arguments after ``ask4help`` (``-m ask4help`` under torchrun), or None."""
    try:
        words = shlex.split(line, comments=True)
    except ValueError:
        return None
    for i, w in enumerate(words):
        if w == "ask4help" and (i == 0 or words[i - 1] == "-m"):
            return words[i + 1 :]
    return None


def _split_command(argv: list[str], known: dict) -> tuple[str | None, list[str]]:
    for n in (2, 1):
        name = " ".join(argv[:n])
        if name in known:
            return name, argv[n:]
    return None, argv


def _flags(args: list[str]) -> list[str]:
    """The long options of a command line, synopsis brackets and ``=value`` stripped."""
    out = []
    for a in args:
        for part in re.split(r"[|\[\]{}]", a):
            if part.startswith("--"):
                out.append(part.split("=", 1)[0])
    return out


def test_the_docs_site_builds_strict(tmp_path):
    """`mkdocs build --strict`: a broken link or anchor, a page not in the nav, a bad API reference
    or a hook that fails is an error."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "NO_MKDOCS_2_WARNING": "1"}
    res = subprocess.run(
        # not -q: it hides the warnings from --strict's count too (a page left out of the nav passed)
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "site" / "reference" / "cli" / "index.html").is_file()
    cli_page = (tmp_path / "site" / "reference" / "cli" / "index.html").read_text()
    assert "ask4help train" in cli_page and "--target-success" in cli_page


def test_the_readme_is_short_and_the_pages_undated():
    """The README stays an entry point (at most 300 lines); no hand-written page carries a date (the
    generated sweep reports do: they record when they ran)."""
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300
    dated = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in doc_files()
        if p.name != "report.md"
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if re.search(r"\b20\d\d-\d\d-\d\d\b", line)
    ]
    assert not dated, dated


def test_every_command_in_the_docs_exists_with_its_flags():
    """Each `ask4help CMD --flag` line of a shell block in the README or the docs names a command the
    CLI has and only flags that command accepts (read from the typer app, as `--help` prints them)."""
    hook = _hook()
    known = hook.cli_commands()
    problems, seen = [], 0
    for path in doc_files():
        for lineno, _, body in shell_blocks(path):
            for line in commands(body):
                argv = ask4help_argv(line)
                if argv is None or not argv or argv[0].startswith("-"):
                    continue
                seen += 1
                name, rest = _split_command(argv, known)
                where = f"{path.relative_to(ROOT)}:{lineno}"
                if name is None:
                    problems.append(f"{where}: no command `ask4help {argv[0]}`")
                    continue
                flags = hook.command_flags(known[name])
                problems += [f"{where}: `ask4help {name}` has no {f}" for f in _flags(rest) if f not in flags]
    assert seen >= 5, "the docs' command blocks were not found"
    assert not problems, "\n".join(problems)


def test_the_flag_check_catches_a_flag_the_cli_lacks():
    hook = _hook()
    known = hook.cli_commands()
    name, rest = _split_command(ask4help_argv("ask4help train --task objectnav --no-such-flag 3"), known)
    assert name == "train" and "--no-such-flag" not in hook.command_flags(known[name])
    assert _flags(rest) == ["--task", "--no-such-flag"]


def marked_blocks(path: Path) -> list[list[str]]:
    """The blocks marked to run, each as its raw lines."""
    return [body for _, marked, body in shell_blocks(path) if marked]


# How much work each command does at tiny size (flag -> value); other flags run as written.
TINY = {
    "train": {"--steps": "512", "--envs": "4"},
    "train-agent": {"--steps": "512", "--envs": "4"},
    "calibrate": {"--episodes": "6"},
    "evaluate": {"--episodes": "6"},
    "sweep": {"--episodes": "4", "--repeats": "1"},
}
# Replaced where a line names them: a calibration of a few episodes bounds success far below 0.9.
TINY_IF_NAMED = {"--target-success": "0.05"}
EXTRA = {"train": ["--no-overlap", "--no-progress"], "train-agent": ["--no-progress"], "calibrate": ["--no-progress"]}


def tiny(argv: list[str], agent: Path | None) -> list[str]:
    """A command line at tiny size: the flags in TINY replaced, objectnav made objectnav-tiny (with
    the tiny agent where the command takes --agent and names none)."""
    cmd, args = argv[0], list(argv[1:])
    sizes = TINY.get(cmd, {})
    out, i = [cmd], 0
    while i < len(args):
        a = args[i]
        if a in sizes or a in TINY_IF_NAMED:
            out += [a, sizes.get(a, TINY_IF_NAMED.get(a))]
            i += 2
            continue
        if a == "--task" and i + 1 < len(args) and args[i + 1] == "objectnav":
            out += ["--task", "objectnav-tiny"]
            i += 2
            continue
        out.append(a)
        i += 1
    for flag, value in sizes.items():
        if flag not in out:
            out += [flag, value]
    out += [f for f in EXTRA.get(cmd, []) if f not in out]
    if (
        agent is not None
        and "objectnav-tiny" in out
        and "--agent" not in out
        and cmd in ("train", "calibrate", "evaluate", "sweep")
    ):
        out += ["--agent", str(agent)]
    return out


def run_block(lines: list[str], run_cli, cwd: Path, agent: Path | None) -> None:
    """Run a block's lines in order: `cd`, `python SCRIPT ...` (in-process, at tiny size) and
    `ask4help ...` (in-process); activating a venv is skipped (this is the venv)."""
    for line in lines:
        words = shlex.split(line, comments=True)
        if not words or words[0] in (".", "source"):
            continue
        if words[0] == "cd":
            cwd = (cwd / words[1]).resolve()
            os.chdir(cwd)
            continue
        if words[0] == "python":
            script = cwd / words[1]
            argv = [str(script), *words[2:], "--steps", "1024", "--envs", "4"]
            saved = sys.argv
            sys.argv = argv
            try:
                runpy.run_path(str(script), run_name="__main__")
            finally:
                sys.argv = saved
            continue
        argv = ask4help_argv(line)
        assert argv is not None, f"a docs block line the test cannot run: {line!r}"
        argv = tiny(argv, agent)
        code, out, err = run_cli(*argv)
        assert code == 0, (line, argv, err[-2000:])


@pytest.fixture(autouse=True)
def _torch_gru(monkeypatch):
    """The pure-torch GRU: at tiny size a first build of the compiled kernel (tests/test_gru_kernel.py
    checks it) would be most of these tests' time."""
    monkeypatch.setenv("ASK4HELP_GRU_KERNEL", "python")


@pytest.fixture
def tiny_agent(tmp_path_factory, run_cli):
    """A frozen objectnav-tiny agent trained for a few hundred frames: the quickstart's shipped
    agent at tiny size."""
    run = tmp_path_factory.mktemp("agent") / "agent"
    code, _, err = run_cli(
        "train-agent", "--task", "objectnav-tiny", "--out", str(run), "--steps", "256", "--envs", "4", "--no-progress"
    )
    assert code == 0, err
    return run / "model.safetensors"


@pytest.mark.slow
def test_the_readme_quickstart_runs(tmp_path, monkeypatch, run_cli, tiny_agent):
    blocks = marked_blocks(ROOT / "README.md")
    assert len(blocks) == 1, "the README has one quickstart block marked to run"
    assert len(blocks[0]) <= 10
    monkeypatch.chdir(tmp_path)
    run_block(commands(blocks[0]), run_cli, tmp_path, tiny_agent)
    assert (tmp_path / "runs" / "sweep" / "report.md").is_file()


@pytest.mark.slow
def test_the_tutorial_runs(tmp_path, monkeypatch, run_cli):
    """The tutorial's blocks, in order (shell variables carry from one to the next), from a copy of
    the repository's example folder."""
    blocks = marked_blocks(DOCS / "tutorial.md")
    assert blocks, "the tutorial has blocks marked to run"
    shutil.copytree(ROOT / "examples" / "minigrid_lavagap", tmp_path / "examples" / "minigrid_lavagap")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path / "examples" / "minigrid_lavagap"))
    try:
        run_block(commands([line for block in blocks for line in block]), run_cli, tmp_path, None)
        cwd = Path.cwd()
    finally:
        for name in ("lavagap", "train_agent"):
            sys.modules.pop(name, None)
    assert (cwd / "runs" / "lava-sweep" / "report.md").is_file()

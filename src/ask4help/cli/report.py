"""``ask4help report``: re-render a sweep's report and plots from its results.json."""

from __future__ import annotations

from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import path_arg
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.report import findings, read_results, write_report
from ask4help.outputs import check_output_dir


def _recorded_calibration(meta: dict) -> dict | None:
    """The calibration beside the sweep's recorded policy, when it is there and readable."""
    from ask4help.evaluation.calibration import load_calibration
    from ask4help.shipped import resolve_recorded

    policy = meta.get("policy")
    if not isinstance(policy, str):
        return None
    try:
        return load_calibration(resolve_recorded(policy))
    except Ask4HelpError:
        return None


@app.command("report")
def report_cmd(
    results: Path = typer.Argument(..., parser=path_arg, help="A sweep's output directory (holding results.json)."),
) -> None:
    """Re-render report.md and the plots of a sweep from its results.json (no evaluation)."""
    path = results / "results.json"
    if not path.is_file():
        raise Ask4HelpError(f"no results.json in {results} (expected the --out directory of ask4help sweep)")
    tables, meta = read_results(path)
    check_output_dir(results, "report")
    write_report(results, tables, meta, findings(tables), _recorded_calibration(meta))
    typer.echo(f"wrote {results}/report.md and the plots")

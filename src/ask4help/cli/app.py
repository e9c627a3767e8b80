"""The ``ask4help`` console script.

Errors a user can cause (a bad flag value, an unknown scene, a bad checkpoint, an output that
cannot be written: any ``OSError``) are printed as one line on stderr, ``error: ...``, with exit
code 2 and no traceback. Warnings of ours (e.g. a resume that skipped a corrupt checkpoint) are
one ``warning: ...`` line.
"""

from __future__ import annotations

import sys

import typer

try:  # recent typer vendors click privately; older typer depends on click itself
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover
    from click import exceptions as click_exceptions

from ask4help.errors import Ask4HelpError

app = typer.Typer(
    name="ask4help",
    help="Learn when a frozen embodied agent should ask an expert for help (Ask4Help).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts say "[default: ...]": literal brackets, not rich markup
)


def _version(value: bool) -> None:
    if value:
        from ask4help._version import __version__

        typer.echo(f"ask4help {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Learn when a frozen embodied agent should ask an expert for help (Ask4Help)."""


# the command modules of ``ask4help.cli``; each adds its commands to ``app`` as it is imported, so
# this order is the order of ``ask4help --help`` (sub-apps such as ``human`` are listed last)
COMMAND_MODULES = (
    "evaluate",
    "improve",
    "human",
    "migrate",
    "replay",
    "sweep",  # sweep, demo
    "report",
    "calibrate",
    "train",
    "train_agent",
    "train_success_predictor",
)


def _register() -> None:
    import importlib

    for name in COMMAND_MODULES:
        importlib.import_module(f"ask4help.cli.{name}")


def _one_line_warnings() -> None:
    import warnings

    from ask4help.evaluation.frames import FrameWarning
    from ask4help.rl.ppo import ResumeWarning

    default = warnings.showwarning
    if getattr(default, "_ask4help", False):
        return

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, (ResumeWarning, FrameWarning)):
            typer.echo(f"warning: {message}", err=True)
        else:
            default(message, category, filename, lineno, file, line)

    show._ask4help = True
    warnings.showwarning = show


def _os_error(e: OSError) -> str:
    what = e.strerror or " ".join(str(e).split()) or type(e).__name__
    where = f": {e.filename}" if getattr(e, "filename", None) else ""
    return f"{what}{where}"


def main(argv: list[str] | None = None) -> None:
    from ask4help.threads import limit_torch_threads

    limit_torch_threads()
    _register()
    _one_line_warnings()
    try:
        code = app(args=argv, standalone_mode=False, prog_name="ask4help")  # a command's typer.Exit(code)
        if isinstance(code, int) and code:
            sys.exit(code)
    except click_exceptions.NoArgsIsHelpError:
        sys.exit(0)  # typer has printed the help
    except Ask4HelpError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except click_exceptions.UsageError as e:
        typer.echo(f"error: {e.format_message()}".replace("\n", " "), err=True)
        sys.exit(2)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(130)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except OSError as e:  # a full disk, a read-only or vanished directory: never a traceback
        typer.echo(f"error: {_os_error(e)}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        sys.exit(130)

import os

import pytest
import torch

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
torch.set_num_threads(1)


@pytest.fixture
def run_cli(capsys):
    """Run the ``ask4help`` CLI in-process; returns (exit code, stdout, stderr)."""
    from ask4help.cli.app import main

    def run(*args: str):
        code = 0
        try:
            main(list(args))
        except SystemExit as e:
            code = e.code or 0
        out = capsys.readouterr()
        return code, out.out, out.err

    return run

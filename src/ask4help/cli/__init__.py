"""The ``ask4help`` command line (typer): one module per command, wired in ``app.py``."""

"""Shared output of the benchmarks: a machine line and a two-column markdown table."""

from __future__ import annotations

import platform


def print_table(rows: list[tuple[str, str]], note: str = "") -> None:
    machine = f"{platform.processor() or platform.machine()}, {platform.system()}, python {platform.python_version()}"
    print(f"machine: {machine}" + (f", {note}" if note else ""))
    print("| measure | value |\n|---|---|")
    for name, value in rows:
        print(f"| {name} | {value} |")

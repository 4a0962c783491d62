"""What every bench prints: markdown tables, and one line about the machine it ran on."""

from __future__ import annotations

import os
import platform


def print_table(columns: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()


def machine_line(*libraries: str) -> str:
    """``machine: <arch>, <n> CPUs (<m> usable), load average a / b / c, Python x.y.z, <libraries>``:
    timings on a shared 2-core machine mean little without the load they were taken under."""
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = " / ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    parts = [
        f"machine: {platform.machine()}",
        f"{os.cpu_count()} CPUs ({affinity} usable)",
        f"load average {load}",
        f"Python {platform.python_version()}",
        *libraries,
    ]
    return ", ".join(parts)

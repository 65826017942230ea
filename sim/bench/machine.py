"""Where a benchmark was measured: the processor, its cores, how busy the machine was when the
benchmark began, the system and the numeric software. Every ``resonance bench`` prints it
(:func:`machine_line`) and keeps it in its JSON (``machine``), since a time means little
without the machine it was taken on (another machine can be 3-4x slower than this project's
2-core one, whose load moves a median by 2x from one day to the next).
"""

from __future__ import annotations

import os
import platform

__all__ = ["describe_machine", "machine_line"]

CPUINFO = "/proc/cpuinfo"


def _cpu_model() -> str:
    """The processor's name (``/proc/cpuinfo``'s ``model name`` on Linux), else what
    :func:`platform.processor` says, else ``"unknown"``."""
    try:
        with open(CPUINFO, encoding="utf-8", errors="replace") as info:
            for line in info:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def describe_machine() -> dict:
    """The machine this process runs on, now: ``{"cpu", "cores", "usable_cores",
    "load_average" ([1, 5, 15] min, or None where the system has none), "platform", "python",
    "numpy", "motor_resonance"}``. Taken before a benchmark's work, the load average is the
    machine's other jobs, not the benchmark's own."""
    import numpy as np

    from sim.version import package_version

    try:
        load = [round(value, 2) for value in os.getloadavg()]
    except OSError:
        load = None
    usable = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
              else os.cpu_count())
    return {"cpu": _cpu_model(), "cores": os.cpu_count(), "usable_cores": usable,
            "load_average": load, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "motor_resonance": package_version()}


def machine_line(machine: dict) -> str:
    """One line saying where a benchmark was measured, from :func:`describe_machine`."""
    cores = f"{machine['cores']} cores"
    if machine["usable_cores"] != machine["cores"]:
        cores += f" ({machine['usable_cores']} usable)"
    load = ("no load average" if machine["load_average"] is None else
            "load average {:.2f} / {:.2f} / {:.2f} (1 / 5 / 15 min) at the start".format(
                *machine["load_average"]))
    return (f"measured on: {machine['cpu']}, {cores}, {load}; {machine['platform']}, "
            f"Python {machine['python']}, numpy {machine['numpy']}, motor-resonance "
            f"{machine['motor_resonance']}")

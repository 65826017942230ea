"""``resonance bench live`` and ``bench soak``: a publisher process and a live session on
loopback, with the real liblsl, measured against the budgets.

``live``: a looping synthetic session (place, pick up, hand over) at ``rate`` Hz for
``seconds``, through the simulated iCub; the figures of :mod:`sim.live.runner` beside the
budgets (8.3 ms per sample at 120 Hz, 10 ms per control tick). ``soak``: the same at 240 Hz for
``minutes``, the session's resident memory sampled every 10 s (growth from the first minute's
end, when every buffer and cache is warm, to the last sample), with the misses and the lost
samples. Both run the session (its control loop, the receiver's and liblsl's threads) on the
last core this process may run on (the publisher goes where the system puts it), run
:class:`sim.bench.stalls.StallWatch` beside the session, a bare real-time loop on each core
that measures the machine's own stalls, and mark each missed tick that fell on a stall of the
session's core (``machine_stalled``).
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from .stalls import STALL_S, StallWatch, on_a_stall

__all__ = ["run_live_benchmark", "resident_mb", "memory_growth_mb"]

MEMORY_PERIOD_S = 10.0
#: When every buffer and cache of a session is warm (s from the benchmark's start).
WARM_AFTER_S = 60.0


def resident_mb() -> float:
    """This process's resident memory (MB), from ``/proc/self/status``."""
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def memory_growth_mb(samples) -> float | None:
    """Resident memory growth (MB) from the first sample at or after :data:`WARM_AFTER_S` to
    the last, of ``samples`` ``[[t (s), MB], ...]``; None when fewer than two samples are that
    late (a session too short to tell a leak from warming up)."""
    warm = [mb for t, mb in samples if t >= WARM_AFTER_S]
    return warm[-1] - warm[0] if len(warm) >= 2 else None


def run_live_benchmark(model, seconds: float, rate_hz: float, seed: int = 0,
                       sim: bool = True, memory: bool = False) -> dict:
    """One looping publisher child and one live session of ``seconds``; the live report plus
    ``memory_mb`` (with ``memory``: the samples ``[[t, MB], ...]`` and the growth)."""
    from sim.commands.live import run_session, start_human, stop_child

    stream = f"motor-resonance-bench-{os.getpid()}"
    session_cpu = max(os.sched_getaffinity(0))
    watch = StallWatch()
    child = start_human(["--synthetic", "session", "--seed", str(seed), "--loop", "--rate",
                         f"{rate_hz:g}"], stream)
    samples, done = [], threading.Event()

    def sample_memory() -> None:
        start = time.monotonic()
        while not done.wait(MEMORY_PERIOD_S):
            samples.append([time.monotonic() - start, resident_mb()])

    sampler = threading.Thread(target=sample_memory, daemon=True)
    try:
        if memory:
            sampler.start()
        report = run_session(model, stream, sim=sim, duration_s=seconds,
                             rng=np.random.default_rng(seed), cpu=session_cpu)
    finally:
        done.set()
        stop_child(child)
        stalls = watch.stop()
    start = report["session_start_lsl_s"]
    for tick in report["missed_ticks"]:
        begin = start + tick["t"]
        tick["machine_stalled"] = on_a_stall(begin - 1e-3 * tick["late_ms"],
                                             begin + 1e-3 * tick["work_ms"], stalls,
                                             cpu=session_cpu)
    report["machine_stalls"] = {
        "threshold_ms": 1e3 * STALL_S, "cores": watch.cpus, "count": len(stalls),
        "max_ms": max((1e3 * late for _, _, late in stalls), default=None),
        "stalls": [{"cpu": cpu, "t": deadline - start, "late_ms": 1e3 * late}
                   for cpu, deadline, late in stalls]}
    if memory:
        sampler.join(timeout=1.0)
        report["memory_mb"] = {"samples": samples,
                               "growth_after_first_minute": memory_growth_mb(samples),
                               "max": max((mb for _, mb in samples), default=None)}
    return report

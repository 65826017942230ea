"""The machine's own stalls, measured beside a live benchmark.

One bare loop per core, each in a process of its own pinned to its core, under real-time
scheduling above every thread of the session (:func:`sim.live.runner.realtime_scheduling`: the
session's threads on the same core cannot hold it up, and its few microseconds of work a
period do not hold them up), sleeps to deadlines every 2 ms on the same clock and does
nothing else; every start later than :data:`STALL_S` is a stall of that core (the machine's
scheduler, or the host of a virtual machine taking the vCPU away), not of this project's
code. At a deadline every 2 ms (about 1 % of a core here), a stall of that core longer than
6 ms cannot go unseen (at 100 Hz, a 10 ms stall was seen only when a deadline fell in its
first 6 ms). A missed tick of a session pinned to a core, that overlaps a stall of that core,
was the machine's.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import time

__all__ = ["STALL_S", "StallWatch", "on_a_stall"]

#: A start this late (s) is a stall (a bare loop's p99 lateness here is under 0.2 ms).
STALL_S = 0.004
PERIOD_S = 0.002
#: How long (s) the watch waits for its watchers to start, all together.
READY_TIMEOUT_S = 30.0
#: What a watcher sends once it watches.
WATCHING = "watching"


def _watch(cpu: int, stop, connection) -> None:
    # A Ctrl-C reaches the whole process group: the benchmark ends its watchers itself
    # (each printed a traceback, and the benchmark lost their stalls with its report). A
    # benchmark that dies ends them too (SIGTERM when it goes, Linux's PR_SET_PDEATHSIG): a
    # real-time loop deaf to Ctrl-C would outlive it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    from sim.live.lsl import pylsl
    from sim.live.runner import CONTROL_PRIORITY, realtime_scheduling

    os.sched_setaffinity(0, {cpu})
    stalls = []
    with realtime_scheduling(CONTROL_PRIORITY + 1):
        connection.send(WATCHING)
        start = pylsl.local_clock()
        k = 1
        while not stop.is_set():
            deadline = start + k * PERIOD_S
            time.sleep(max(deadline - pylsl.local_clock(), 0.0))
            late = pylsl.local_clock() - deadline
            if late > STALL_S:
                stalls.append((cpu, deadline, late))
            k = max(k + 1, int((pylsl.local_clock() - start) / PERIOD_S) + 1)
    connection.send(stalls)
    connection.close()


class StallWatch:
    """A bare loop on each of ``cpus`` (default: every core this process may run on), each in
    a spawned process, from construction (which returns once each watches) to :meth:`stop`,
    which returns their stalls,
    ``[(core, deadline on LSL's clock, lateness), ...]`` (s), in time order."""

    def __init__(self, cpus=None):
        context = multiprocessing.get_context("spawn")
        self.cpus = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
        self._stop = context.Event()
        self._watchers = []
        for cpu in self.cpus:
            receive, send = context.Pipe(duplex=False)
            process = context.Process(target=_watch, args=(cpu, self._stop, send), daemon=True)
            process.start()
            send.close()
            self._watchers.append((process, receive))
        # Each watches (and ignores Ctrl-C) before the session starts (a spawned process
        # takes about a second to import), all waited for until one deadline.
        deadline = time.monotonic() + READY_TIMEOUT_S
        self._ready = []
        for _, receive in self._watchers:
            try:
                ready = receive.poll(max(deadline - time.monotonic(), 0.0))
                self._ready.append(ready and receive.recv() == WATCHING)
            except (EOFError, OSError):
                self._ready.append(False)  # died starting: it sends nothing more

    def stop(self, timeout_s: float = 10.0) -> list[tuple[int, float, float]]:
        self._stop.set()
        stalls = []
        for (process, receive), ready in zip(self._watchers, self._ready, strict=True):
            try:
                if not ready and receive.poll(timeout_s):
                    receive.recv()  # its "watching", later than the start waited for
                stalls += receive.recv() if receive.poll(timeout_s) else []
            except (EOFError, OSError):
                pass  # a watcher that died (killed) sent nothing: its core's stalls unknown
            receive.close()
            process.join(timeout=1.0)
            if process.is_alive():
                process.kill()
        return sorted(stalls, key=lambda stall: stall[1])


def on_a_stall(tick_deadline: float, tick_end: float, stalls, cpu: int | None = None) -> bool:
    """Whether a tick, from its deadline to its end (LSL clock, s), overlaps a stall of the bare
    loop on ``cpu`` (any core when None): from the loop's deadline to its start, give or take
    one of its periods."""
    return any(deadline - PERIOD_S < tick_end and deadline + late + PERIOD_S > tick_deadline
               for core, deadline, late in stalls if cpu is None or core == cpu)

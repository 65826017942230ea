"""The machine's own stalls, measured beside a live benchmark.

A bare loop in a process of its own, under the same scheduler as the session
(:func:`sim.live.runner.realtime_scheduling`), sleeps to 100 Hz deadlines on the same clock
and does nothing else; every start later than :data:`STALL_S` is a stall of the machine (its
scheduler, or the host of a virtual machine taking its vCPUs), not of this project's code. A
missed tick of the session that falls on such a stall was the machine's.
"""

from __future__ import annotations

import multiprocessing

__all__ = ["STALL_S", "StallWatch", "on_a_stall"]

#: A start this late (s) is a stall (a bare loop's p99 lateness here is under 0.2 ms).
STALL_S = 0.004
PERIOD_S = 0.01


def _watch(stop, connection) -> None:
    from sim.live.lsl import pylsl
    from sim.live.runner import realtime_scheduling, sleep_until

    stalls = []
    with realtime_scheduling():
        start = pylsl.local_clock()
        k = 1
        while not stop.is_set():
            deadline = start + k * PERIOD_S
            sleep_until(deadline)
            late = pylsl.local_clock() - deadline
            if late > STALL_S:
                stalls.append((deadline, late))
            k = max(k + 1, int((pylsl.local_clock() - start) / PERIOD_S) + 1)
    connection.send(stalls)
    connection.close()


class StallWatch:
    """The bare loop in a spawned process, from construction to :meth:`stop`, which returns
    its stalls, ``[(deadline on LSL's clock, lateness), ...]`` (s)."""

    def __init__(self):
        context = multiprocessing.get_context("spawn")
        self._stop = context.Event()
        self._receive, send = context.Pipe(duplex=False)
        self._process = context.Process(target=_watch, args=(self._stop, send), daemon=True)
        self._process.start()
        send.close()

    def stop(self, timeout_s: float = 10.0) -> list[tuple[float, float]]:
        self._stop.set()
        stalls = self._receive.recv() if self._receive.poll(timeout_s) else []
        self._process.join(timeout=1.0)
        if self._process.is_alive():
            self._process.kill()
        return stalls


def on_a_stall(tick_start: float, tick_end: float, stalls, margin_s: float = PERIOD_S) -> bool:
    """Whether a tick that ran from ``tick_start`` to ``tick_end`` (LSL clock, s), or the
    ``margin_s`` before it, overlaps a stall of the bare loop (its deadline to its start)."""
    return any(deadline < tick_end and deadline + late > tick_start - margin_s
               for deadline, late in stalls)

"""A live session: the pipeline on every streamed sample as it arrives, the robot's control at
100 Hz in real time, a watchdog, and every figure measured.

Two threads share the follower (:class:`sim.robot.embodiment.EmbodiedFollower`, or the
pipeline alone with an ideal hand) under one lock: the receiver's (:mod:`sim.live.consumer`)
runs a pipeline step on each sample the moment it arrives; this module's loop runs the control
ticks on deadlines from the start time, ``t0 + k / control_hz`` on LSL's monotonic clock (never
``sleep(dt)`` in a loop, which drifts). The session's clock is LSL's, shifted to start at 0.

**Watchdog** (wall time since the last sample): a command is used for at most
``command_fresh_s`` after its sample, then the hand holds where it is; at ``hold_s`` (200 ms)
the stall is reported; at ``rest_s`` (1 s) the hand goes back to rest and the pipeline is
reset (the gate to idle, the evidence to zero), reported too; when samples return (the same
sender, or a restarted one: the receiver resolves the name again) the session resumes. A
sender whose clock restarts or jumps back is handled by the pipeline itself (the filter
restarts and the gate resets, :mod:`intent.kalman`). Every fault goes to the JSON and the trace.

**Measured**: samples received and lost (gaps between timestamps at the nominal rate),
stream-to-command latency (from a sample's timestamp, on this machine's clock, to the end of
the pipeline step it fed), the control tick's period and its deadline misses (a tick whose
work ends after the next tick's deadline), and the outcome as in replay.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from intent.gate import PHASES
from intent.pipeline import pipeline_initial_state

from .lsl import pylsl

__all__ = ["WatchdogConfig", "LiveSession"]


@dataclass(frozen=True)
class WatchdogConfig:
    """Seconds without a sample after which: the last command is no longer applied
    (``command_fresh_s``), the stall is reported (``hold_s``), the hand goes back to rest and
    the pipeline resets (``rest_s``). ``control_hz``: the control loop's rate."""

    command_fresh_s: float = 0.05
    hold_s: float = 0.2
    rest_s: float = 1.0
    control_hz: float = 100.0


@dataclass
class _Figures:
    latencies: list = field(default_factory=list)
    tick_starts: list = field(default_factory=list)
    misses: int = 0
    faults: list = field(default_factory=list)
    movements: list = field(default_factory=list)


def _quantiles_ms(values) -> dict:
    if not values:
        return {"p50": None, "p99": None, "max": None}
    values = 1e3 * np.asarray(values)
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


class LiveSession:
    """One live session (see the module docstring).

    Parameters
    ----------
    follower : EmbodiedFollower or sim.replay.session.IdealFollower
        Started at the person's first sample; its trial is judged as a handover.
    watchdog : WatchdogConfig
    tracer : object, optional
        Receives ``event(t, text, level)`` for each fault (and the follower's observers).
    """

    def __init__(self, follower, watchdog: WatchdogConfig | None = None, tracer=None):
        self.follower = follower
        self.watchdog = watchdog or WatchdogConfig()
        self.tracer = tracer
        self.lock = threading.Lock()
        self.t0 = pylsl.local_clock()
        self.figures = _Figures()
        self._last_sample_wall = None
        self._wrist = None
        self._stalled = self._rested = False
        self._phase = "idle"
        self._movement_start = None
        self._decided = "undecided"

    # The receiver's thread ---------------------------------------------------------------
    def on_sample(self, timestamp: float, position) -> None:
        """One sample (corrected LSL time, s; task-frame position, m, or None)."""
        with self.lock:
            if self._last_sample_wall is None:
                self.follower.start_clock(timestamp - self.t0)
            record = self.follower.sample(timestamp - self.t0, position)
            done = pylsl.local_clock()
            self.figures.latencies.append(done - timestamp)
            self._last_sample_wall = done
            if position is not None:
                self._wrist = np.asarray(position, dtype=float)
            if self._stalled or self._rested:
                self.fault("stream resumed", "samples arrive again")
                self._stalled = self._rested = False
            if record.kalman_event == "restart":
                self.fault("clock restart", "the sender's clock went back or stood still: "
                                            "filter and gate reset")
            self._track_movement(record)

    def fault(self, kind: str, detail: str) -> None:
        """Record a fault (any thread) at the session's time."""
        t = pylsl.local_clock() - self.t0
        self.figures.faults.append({"t": t, "kind": kind, "detail": detail})
        if self.tracer is not None:
            self.tracer.event(t, f"{kind}: {detail}", level="WARN")

    def _track_movement(self, record) -> None:
        if record.gate_phase == self._phase:
            return
        if self._phase == "idle":
            self._movement_start = record.t
        elif record.gate_phase == "idle" and self._movement_start is not None:
            self.figures.movements.append({"start": self._movement_start, "end": record.t,
                                           "decision": self._decided})
        if record.gate_phase in ("handover", "place"):
            self._decided = record.gate_phase
        elif record.gate_phase == "observing" and self._phase == "idle":
            self._decided = "undecided"
        self._phase = record.gate_phase

    # The control loop ---------------------------------------------------------------------
    def run(self, duration_s: float | None = None, should_stop=None) -> None:
        """Control ticks until ``duration_s`` has passed or ``should_stop()`` is true."""
        period = 1.0 / self.watchdog.control_hz
        k = 0
        while True:
            deadline = self.t0 + k * period
            while True:
                remaining = deadline - pylsl.local_clock()
                if remaining <= 0.0:
                    break
                time.sleep(min(remaining, 0.002))
            start = pylsl.local_clock()
            self.figures.tick_starts.append(start)
            now = start - self.t0
            if duration_s is not None and now >= duration_s:
                return
            if should_stop is not None and should_stop():
                return
            self._tick(now, start)
            if pylsl.local_clock() > deadline + period:
                self.figures.misses += 1
            k += 1
            # A tick that overran: the next deadline is the first one still ahead.
            k = max(k, int(math.ceil((pylsl.local_clock() - self.t0) / period)))

    def _tick(self, now: float, wall: float) -> None:
        with self.lock:
            if self._last_sample_wall is None or self._wrist is None:
                return
            silent = wall - self._last_sample_wall
            if silent > self.watchdog.hold_s and not self._stalled:
                self._stalled = True
                self.fault("stream stalled", f"no sample for {1e3 * self.watchdog.hold_s:.0f} "
                                             "ms: the hand holds")
            if silent > self.watchdog.rest_s and not self._rested:
                self._rested = True
                self.follower.state = pipeline_initial_state()
                self.follower.record = None
                self.fault("stream lost", f"no sample for {self.watchdog.rest_s:g} s: back to "
                                          "rest, gate reset")
            hold = self.watchdog.command_fresh_s < silent <= self.watchdog.rest_s
            self.follower.advance(now, self._wrist, hold=hold)

    # The report ---------------------------------------------------------------------------
    def report(self, receiver) -> dict:
        """The live JSON (see :mod:`sim.commands.live`)."""
        periods = np.diff(self.figures.tick_starts)
        monitor = getattr(self.follower, "monitor", None)
        if monitor is not None:
            self.follower.end_trial()
        movements = list(self.figures.movements)
        if self._phase != "idle" and self._movement_start is not None:
            movements.append({"start": self._movement_start, "end": None,
                              "decision": self._decided})
        if monitor is not None and monitor.hand_t:
            hand_t, hand = np.asarray(monitor.hand_t), np.asarray(monitor.hand)
            away = np.linalg.norm(hand - monitor.rest_position, axis=1)
            for movement in movements:
                inside = (hand_t >= movement["start"]) & (
                    hand_t <= (movement["end"] if movement["end"] is not None else np.inf))
                movement["max_hand_from_rest_m"] = float(away[inside].max()) \
                    if inside.any() else 0.0
        return {
            "samples": {"received": receiver.received, "lost": receiver.lost,
                        "backward": receiver.backward, "rate_hz": receiver.rate_hz,
                        "unit": receiver.layout.unit,
                        "channels": [receiver.layout.labels[i] for i in receiver.layout.indices]},
            "latency_ms": _quantiles_ms(self.figures.latencies),
            "tick_period_ms": _quantiles_ms(list(periods)),
            "ticks": len(self.figures.tick_starts), "deadline_misses": self.figures.misses,
            "budget_ms": {"per_sample": 1e3 / receiver.rate_hz if receiver.rate_hz else None,
                          "per_tick": 1e3 / self.watchdog.control_hz},
            "faults": self.figures.faults,
            "movements": movements,
            "outcome": None if monitor is None else monitor.outcome(),
            "transfer_time": (None if monitor is None or math.isnan(monitor.transfer_t)
                              else monitor.transfer_t),
            "closest_hands_m": (None if monitor is None or not math.isfinite(monitor.closest_m)
                                else monitor.closest_m),
            "max_hand_from_rest_m": None if monitor is None else monitor.max_from_rest_m,
            "gate_phases": list(PHASES),
        }

"""A live session: the pipeline on every streamed sample as it arrives, the robot's control at
100 Hz in real time, a watchdog, and every figure measured.

Two threads share the follower (:class:`sim.robot.embodiment.EmbodiedFollower`, or the
pipeline alone with an ideal hand) under one lock: the receiver's (:mod:`sim.live.consumer`)
runs a pipeline step on each sample the moment it arrives; this module's loop runs the control
ticks on deadlines from the start time, ``t0 + k / control_hz`` on LSL's monotonic clock (never
``sleep(dt)`` in a loop, which drifts). The session's clock is LSL's, shifted to start at 0.
Each tick sends its command first and then lets the simulated world's physics catch up, within
a budget. Under real-time scheduling the priorities are rate-monotonic: the control loop's
command above the receiver's pipeline steps above the simulated physics
(:data:`CONTROL_PRIORITY`, :data:`REALTIME_PRIORITY`, :data:`PHYSICS_PRIORITY`), and a session
can be given a core of its own (:func:`pinned_to`).

**Watchdog** (wall time since the last sample): a command is used for at most
``command_fresh_s`` after the last sample with a measured wrist, then the hand holds where it
is (the pipeline's coasting over an occlusion does not move the robot); at ``hold_s`` (200 ms)
the stall is reported; at ``rest_s`` (1 s) the hand goes back to rest and the pipeline is
reset (the gate to idle, the evidence to zero), reported too; when samples return (the same
sender, or a restarted one: the receiver resolves the name again) the session resumes. Samples
that arrive without a wrist the session can use, not finite (the marker occluded) or further
than ``wrist_range_m`` from the model's handover point (read as missing: a unit or a frame
gone wrong), are stepped as missing: the pipeline coasts over them as over an occlusion and
its gate disengages after the model's ``gate.stream_timeout_s``, which is reported
(``wrist missing``); with no measured wrist for ``rest_s`` the hand goes back to rest and the
pipeline is reset, as for a silent stream; from ``command_fresh_s`` on, the hand holds. A
sender whose clock restarts or jumps back is handled by the pipeline itself (the filter
restarts and the gate resets, :mod:`intent.kalman`). Every fault goes to the JSON and the trace.

**Measured**: samples received and lost (gaps between timestamps at the nominal rate),
stream-to-command latency (from a sample's timestamp, on this machine's clock, to the end of
the pipeline step it fed), the control tick's period, its deadline misses (a tick whose
command reaches the arm after the next tick's deadline, and each deadline that passed with no
tick at all while one overran: ``skipped_deadlines``) and overruns (a tick whose whole work,
the simulated world's physics after the command included, ends after it), how far the simulated
world lags the clock (its physics stops :data:`PHYSICS_RESERVE_S` before the next deadline and
catches up at the next tick; lagging more than :data:`WORLD_BEHIND_S` is a fault), and the
outcome as in replay, per movement, with one more: ``unfinished``, a session that ended during
a handover decided less than :data:`UNFINISHED_S` before, not taken yet.
"""

from __future__ import annotations

import gc
import glob
import math
import os
import sys
import threading
import time
from array import array
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from intent.gate import PHASES
from intent.pipeline import COMMAND_FRESH_S, pipeline_initial_state

from .lsl import pylsl

__all__ = ["WatchdogConfig", "LiveSession", "SampleRecorder", "pinned_to", "realtime_scheduling",
           "sleep_until", "staged_path", "thread_priority"]

RECORD_FLUSH_S = 0.1
#: A tick's physics stops this long (s) before the next tick's deadline (a physics step takes
#: 0.4 ms median, under 1 ms at most, in the demo's replays), so that the simulated world's
#: catching up cannot make the next tick start late; the rest is stepped at the next tick.
PHYSICS_RESERVE_S = 0.002
#: A simulated world lagging the clock by more than this (s) is a fault (reported once per
#: episode): its physics does not keep up.
WORLD_BEHIND_S = 0.1
#: At the end of a session the robot's hand is brought back to rest (or, holding a taken
#: object, carried back) for at most this long (s): 0.3 m at the controller's 0.25 m/s rest
#: speed takes 1.2 s.
PARK_S = 3.0
#: The hand is parked once it is within this (m) of the rest position (its target there), or,
#: holding a taken object alone, of where the carry back brings it.
PARKED_M = 0.01
#: A handover decided less than this (s) before the session ended (stopped, or its duration
#: over), the object not taken yet, is ``unfinished``; decided longer before, a ``timeout``:
#: the demo's handovers are taken 1.0 s after the leader's onset (README).
UNFINISHED_S = 3.0


def staged_path(target) -> tuple[Path, Path]:
    """``(where, final)``: where a session's output ``target`` is written until the session's
    first sample, and where it is renamed to then. ``final`` is ``target`` with its links
    resolved (a link is written through, not replaced by a file); ``where`` is beside it (the
    same file system, so that the rename is atomic), hidden and named by the process. A
    target that exists and is not a regular file (``/dev/null``, a FIFO) is written in place,
    ``where == final``: renamed over, it would be replaced by a file. Hidden files left
    beside ``final`` by a process that no longer runs (killed before its first sample) are
    removed. A session that never begins leaves a regular ``target`` as it was."""
    final = Path(os.path.realpath(target))
    if final.exists() and not final.is_file():
        return final, final
    for left in final.parent.glob(f".{glob.escape(final.name)}.*.partial"):
        pid = left.name[len(final.name) + 2:-len(".partial")]
        if pid.isdigit() and not _running(int(pid)):
            left.unlink(missing_ok=True)
    return final.with_name(f".{final.name}.{os.getpid()}.partial"), final


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs (this machine)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's
    return True


class SampleRecorder:
    """The samples as the pipeline saw them, in the trial layout (``t,leader_x,leader_y,
    leader_z``: the session's clock, s; the task frame, m; missing samples, and wrists read as
    missing, empty), each number written exactly (shortest round-trip form), flushed every
    :data:`RECORD_FLUSH_S` so that a crash loses at most the last 100 ms. A sample not after
    the last one written (a duplicate, a sender's clock gone back: the trial layout's times
    increase, and replay refuses a file whose do not) is left out and counted (``skipped``);
    the receiver drops samples stamped more than 200 ms off this machine's clock, so a clock
    gone back leaves out at most 0.4 s.

    A replay of the file computes what the live pipeline did, bit for bit, up to the first
    sample left out (all of it when ``skipped`` is 0). The live pipeline saw the samples left
    out and the replay does not: a clock gone back by more than the filter's
    ``clock_back_tolerance_s`` (50 ms) restarted the live filter and reset its gate (as did
    ``max_dropped_in_row``, 10, samples in a row not after it), a reset the replay does not
    make, so its decisions after that sample can differ from the live ones.

    The file is written under :func:`staged_path` until :meth:`commit` renames it into place
    (the session's first sample): an earlier recording at ``path`` is kept by a session that
    never begins, whose :meth:`close` removes its own."""

    def __init__(self, path):
        # As the trace's: a recording in a new folder makes it.
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.staged, self.path = staged_path(path)
        self.committed = False
        self._handle = self.staged.open("w", encoding="utf-8", newline="\n")
        self._handle.write("t,leader_x,leader_y,leader_z\n")
        self._flushed = time.monotonic()
        self._last_t = -math.inf
        self.skipped = 0

    def write(self, t: float, position) -> None:
        """One sample: ``t`` (s) and ``position (3,)`` (m) or None when missing."""
        if not t > self._last_t:
            self.skipped += 1
            return
        self._last_t = t
        cells = ["", "", ""] if position is None else [repr(float(v)) for v in position]
        self._handle.write(f"{float(t)!r},{','.join(cells)}\n")
        now = time.monotonic()
        if now - self._flushed >= RECORD_FLUSH_S:
            self._handle.flush()
            self._flushed = now

    def commit(self) -> None:
        """The recording at its path from now on (written on there, flushed as before)."""
        if not self.committed:
            self._handle.flush()
            if self.staged != self.path:
                os.replace(self.staged, self.path)
            self.committed = True

    def close(self) -> None:
        self._handle.flush()
        self._handle.close()
        if not self.committed and self.staged != self.path:
            self.staged.unlink(missing_ok=True)


@dataclass(frozen=True)
class WatchdogConfig:
    """Seconds without a measured wrist (no sample, or samples without a usable one) after which
    the last command is no longer applied and the hand holds (``command_fresh_s``, wall time:
    the pipeline's own hold, :data:`intent.pipeline.COMMAND_FRESH_S`, is on the stream's), the
    hand goes back to rest and the pipeline resets (``rest_s``); seconds without any sample
    after which the stall is reported (``hold_s``). ``control_hz``: the control loop's
    rate. ``wrist_range_m``: a wrist further than this (m) from the model's handover point
    is read as missing (no handover is within 3 m; a wrist streamed in millimetres declared
    as metres is hundreds of metres away)."""

    command_fresh_s: float = COMMAND_FRESH_S
    hold_s: float = 0.2
    rest_s: float = 1.0
    control_hz: float = 100.0
    wrist_range_m: float = 3.0


@dataclass
class _Figures:
    """What is measured; the per-sample and per-tick series are packed doubles (8 bytes each:
    an hour at 240 Hz is 7 MB), everything else is per event."""

    latencies: array = field(default_factory=lambda: array("d"))
    tick_starts: array = field(default_factory=lambda: array("d"))
    tick_lateness: array = field(default_factory=lambda: array("d"))
    tick_work: array = field(default_factory=lambda: array("d"))
    tick_command: array = field(default_factory=lambda: array("d"))
    world_lag: array = field(default_factory=lambda: array("d"))
    #: Deadlines that passed with no tick, by the index of the tick that overran them.
    skips: dict = field(default_factory=dict)
    transfers: list = field(default_factory=list)
    faults: list = field(default_factory=list)
    movements: list = field(default_factory=list)


def _quantiles_ms(values) -> dict:
    values = 1e3 * np.asarray(values, dtype=float)
    if not values.size:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


def _misses_and_overruns(figures: _Figures, period: float) -> tuple[int, int]:
    """Deadline misses (ticks whose command came after the next deadline, and deadlines that
    passed with no tick) and overruns (ticks whose whole work ended after it)."""
    lateness = np.asarray(figures.tick_lateness)
    missed = int(np.count_nonzero(lateness + np.asarray(figures.tick_command) > period))
    overran = int(np.count_nonzero(lateness + np.asarray(figures.tick_work) > period))
    return missed + sum(figures.skips.values()), overran


def _missed_ticks(figures: _Figures, period: float, t0: float) -> list:
    """Each tick that missed its deadline or overran: its start (session clock, s), its
    start's lateness, when it sent the command and its whole work (ms from its start), which
    tell a tick started late by the machine from one whose own work took too long, whether its
    command missed, and how many deadlines passed with no tick after it (``skipped_after``)."""
    lateness = np.asarray(figures.tick_lateness)
    work = np.asarray(figures.tick_work)
    command = np.asarray(figures.tick_command)
    late = np.flatnonzero(lateness + work > period)
    starts = np.asarray(figures.tick_starts)[:lateness.size] - t0
    return [{"t": float(starts[i]), "late_ms": 1e3 * float(lateness[i]),
             "command_ms": 1e3 * float(command[i]), "work_ms": 1e3 * float(work[i]),
             "missed": bool(lateness[i] + command[i] > period),
             "skipped_after": figures.skips.get(int(i), 0)} for i in late]


#: The real-time priority asked for (SCHED_FIFO; 1-99, low: above every normal process, below
#: the kernel's own real-time threads): the session's, its receiver's and liblsl's threads.
REALTIME_PRIORITY = 10
#: Within a session (rate-monotonic: the tightest deadline first): the control loop above the
#: receiver, so that a backlog of samples after a stall cannot keep a tick from starting on
#: time on a shared core; the simulated world's physics below it, so that a sample arriving
#: during the physics is stepped at once.
CONTROL_PRIORITY = REALTIME_PRIORITY + 1
PHYSICS_PRIORITY = REALTIME_PRIORITY - 1


@contextmanager
def realtime_scheduling(priority: int = REALTIME_PRIORITY):
    """Real-time scheduling (``SCHED_FIFO``, ``priority``) for the calling thread and every
    thread it starts inside the block (threads inherit it: the receiver's and liblsl's own, so
    that a normal process cannot hold up a thread the control loop waits for, through the
    interpreter's lock); the previous policy is restored after. A system that does not permit
    it keeps the normal scheduler. Yields which one runs."""
    try:
        previous = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError):
        yield "normal (real-time scheduling not permitted)"
        return
    try:
        yield f"SCHED_FIFO, priority {priority}"
    finally:
        os.sched_setscheduler(0, *previous)


@contextmanager
def thread_priority(priority: int):
    """The calling thread's real-time priority ``priority`` inside the block, the previous one
    after (nothing changes for a thread not under ``SCHED_FIFO``)."""
    if os.sched_getscheduler(0) != os.SCHED_FIFO:
        yield
        return
    previous = os.sched_getparam(0)
    os.sched_setparam(0, os.sched_param(priority))
    try:
        yield
    finally:
        os.sched_setparam(0, previous)


@contextmanager
def pinned_to(cpu: int | None):
    """The calling thread, and every thread it starts inside the block (the receiver's,
    liblsl's), on core ``cpu`` only (None: wherever the system puts them), as a real-time
    controller is given a core of its own: a thread the control loop waits for (through the
    interpreter's lock) is then never held up on another core. The calling thread's previous
    cores are restored after. Raises ValueError for a core this process may not run on."""
    if cpu is None:
        yield None
        return
    previous = os.sched_getaffinity(0)
    if cpu not in previous:
        raise ValueError(f"core {cpu} is not one this process may run on "
                         f"({', '.join(map(str, sorted(previous)))})")
    os.sched_setaffinity(0, {cpu})
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, previous)


def sleep_until(deadline: float) -> None:
    """Sleep until ``deadline`` (LSL clock, s): in one sleep to within 1 ms of it, then in
    short ones (a sleep overshoots by up to a millisecond; the last one may be late by
    0.2 ms at most)."""
    remaining = deadline - pylsl.local_clock()
    if remaining > 0.0015:
        time.sleep(remaining - 0.001)
    while (remaining := deadline - pylsl.local_clock()) > 0.0:
        time.sleep(min(remaining, 0.0002))


def _session_outcome(monitor, movements, ended_t: float) -> str:
    """A live session's outcome: its first failure (``contact``, ``drop``), else ``success``
    when every movement decided a handover was taken, else ``timeout`` when one of them ended
    (the gate idle again) with the object not taken, or is under way at ``ended_t`` (s, the
    session's clock) with a handover decided more than :data:`UNFINISHED_S` before, else
    ``unfinished``: the session ended (stopped, or its ``--duration`` over) during a handover
    decided too recently to judge; ``stayed`` (or ``reached``) for a session of placements
    only."""
    failures = [(t, name) for t, name in ((monitor.contact_t, "contact"),
                                          (monitor.drop_t, "drop")) if not math.isnan(t)]
    if failures:
        return min(failures)[1]
    handovers = [m for m in movements if m["decision"] == "handover"]
    if handovers:
        missed = [m for m in handovers if not m["taken"]]
        if not missed:
            return "success"
        timed_out = any(m["end"] is not None or ended_t - m["handover_t"] > UNFINISHED_S
                        for m in missed)
        return "timeout" if timed_out else "unfinished"
    moved = any((m["max_hand_from_rest_m"] or 0.0) > monitor.config.stayed_radius_m
                for m in movements)
    return "reached" if moved else "stayed"


def _parked(follower) -> bool:
    """Whether ``follower``'s robot is parked: holding nothing, its hand target at rest and the
    hand within :data:`PARKED_M` (m) of it; or holding a taken object alone (the person has
    let go), the carry back over (its point reached, or as near as the arm gets:
    :attr:`~sim.robot.controller.ArmController.carry_over`) and the hand within
    :data:`PARKED_M` of its target. An object both hands hold is not parked, whatever the
    hand does: the controller holds the target still there, out toward the person."""
    controller, scene = follower.controller, follower.scene
    hand = scene.robot.hand_position()
    if scene.robot_grip is None:
        return controller.at_rest and float(
            np.linalg.norm(hand - controller.rest_position)) < PARKED_M
    if scene.person_grip is not None:
        return False
    return controller.carry_over and float(np.linalg.norm(hand - controller.target)) < PARKED_M


class LiveSession:
    """One live session (see the module docstring).

    Parameters
    ----------
    follower : EmbodiedFollower or sim.replay.session.IdealFollower
        Started at the person's first sample; its trial is judged as a handover.
    watchdog : WatchdogConfig
    tracer : object, optional
        Receives ``coupling(kind)`` (the follower's model's, which names Psi's series) at
        once, ``event(t, text, level)`` for each fault (and the follower's observers), and
        ``thresholds(t, upper, lower)`` at the first sample and at :meth:`close` (the SPRT's
        thresholds beside the evidence, as a replay's trace has them).
    record : path-like, optional
        Record every sample (:class:`SampleRecorder`); :meth:`close` closes it.
    staged : sequence of (path, path), optional
        Files written under a temporary name (:func:`staged_path`, the trace) renamed to
        their target at the first sample, as the recording is: a session that never begins
        replaces no earlier output.
    """

    def __init__(self, follower, watchdog: WatchdogConfig | None = None, tracer=None,
                 record=None, staged=()):
        self.follower = follower
        self.staged = list(staged)
        self.recorder = SampleRecorder(record) if record is not None else None
        self.watchdog = watchdog or WatchdogConfig()
        self.tracer = tracer
        if tracer is not None:
            tracer.coupling(follower.model.coupling_kind)
        self.lock = threading.Lock()
        self.t0 = pylsl.local_clock()
        self.figures = _Figures()
        #: Which scheduler the session ran under and the core it was pinned to (set by
        #: whoever started it, see :func:`realtime_scheduling` and :func:`pinned_to`).
        self.scheduling = "normal"
        self.session_cpu = None
        self._last_sample_wall = self._last_measured_wall = None
        #: The first sample's time (session clock, s), None until one reached the pipeline:
        #: the session's ``duration_s`` counts from it.
        self.first_sample_t = None
        self._last_t = None
        self._wrist = None
        self._stalled = self._rested = self._behind = self._unseen = self._far = False
        self._phase = "idle"
        self._movement_start = None
        self._decided = "undecided"
        self._handover_t = None
        self._movement_away = 0.0
        self._taken = False
        self._commanded = None
        #: The switch interval and freeze count :meth:`run` found (None before it ran).
        self._interpreter = None
        if hasattr(follower, "on_command"):
            follower.on_command(self._command_sent)

    def _command_sent(self) -> None:
        if self._commanded is None:
            self._commanded = pylsl.local_clock()

    # The receiver's thread ---------------------------------------------------------------
    def on_sample(self, timestamp: float, position) -> None:
        """One sample (corrected LSL time, s; task-frame position, m, or None)."""
        t = timestamp - self.t0
        with self.lock:
            if self._last_sample_wall is None:
                # The session has begun: its outputs replace any earlier ones now.
                if self.recorder is not None:
                    self.recorder.commit()
                for path, target in self.staged:
                    if path != target:
                        os.replace(path, target)
                self.follower.start_clock(t)
                self._thresholds(t)
                self.first_sample_t = pylsl.local_clock() - self.t0
            self._last_t = t
            position = self._in_range(position)
            record = self.follower.sample(t, position)
            if self.recorder is not None:
                self.recorder.write(t, position)
            done = pylsl.local_clock()
            self.figures.latencies.append(done - timestamp)
            self._last_sample_wall = done
            if position is not None:
                self._wrist = np.asarray(position, dtype=float)
                self._last_measured_wall = done
                if self._stalled or self._rested or self._unseen:
                    self.fault("stream resumed", "samples arrive again")
                    self._stalled = self._rested = self._unseen = False
            if record.kalman_event == "restart":
                self.fault("clock restart", "the sender's clock went back or stood still: "
                                            "filter and gate reset")
            self._track_movement(record)

    def _in_range(self, position):
        """``position`` (3,) (m), or None when it is missing or further than
        ``wrist_range_m`` from the model's handover point (the first of each run reported)."""
        if position is None:
            return None
        away = float(np.linalg.norm(np.asarray(position, dtype=float)
                                    - self.follower.model.handover_point))
        if away <= self.watchdog.wrist_range_m:
            self._far = False
            return position
        if not self._far:
            self._far = True
            self.fault("wrist out of range", f"a wrist {away:.3g} m from the handover point "
                                             f"(more than {self.watchdog.wrist_range_m:g} m: "
                                             "the stream's unit, --channels or --frame?): "
                                             "read as missing")
        return None

    def fault(self, kind: str, detail: str) -> float:
        """Record a fault (any thread) at the session's time. A sender back after it
        vanished (``stream back``, from the receiver's thread, which does not hold the
        session's lock) resets the pipeline if the watchdog has not already: it may be
        another sender, or the same one after any time, and nothing of the movement before
        it (its evidence, the engagement) holds for its samples; the movement under way ends
        there, as at the watchdog's reset. Returns the fault's time (s, the session's clock)."""
        t = pylsl.local_clock() - self.t0
        self.figures.faults.append({"t": t, "kind": kind, "detail": detail})
        if self.tracer is not None:
            self.tracer.event(t, f"{kind}: {detail}", level="WARN")
        if kind == "stream back":
            with self.lock:
                if not self._rested:
                    self._reset_pipeline()
                    self._end_movement(t)
        return t

    def _reset_pipeline(self) -> None:
        """The gate idle, the evidence zero, the partner forgotten (the lock held)."""
        self.follower.state = pipeline_initial_state()
        self.follower.record = None

    def _end_movement(self, t: float) -> None:
        """The movement under way, if any, ends at ``t`` (s, the session's clock): the
        pipeline was reset (the gate idle), so the movement is over there, not when samples
        next come (the lock held)."""
        if self._phase != "idle" and self._movement_start is not None:
            self.figures.movements.append(self._movement(t))
        self._phase = "idle"
        self._movement_start = None

    def _track_movement(self, record) -> None:
        if record.gate_phase == self._phase:
            return
        if self._phase == "idle":
            self._movement_start = record.t
        elif record.gate_phase == "idle" and self._movement_start is not None:
            self.figures.movements.append(self._movement(record.t))
        if self._phase == "idle":
            self._movement_away = 0.0
            self._handover_t = None
        if record.gate_phase in ("handover", "place"):
            self._decided = record.gate_phase
            if record.gate_phase == "handover":
                self._handover_t = record.t
        elif record.gate_phase == "observing" and self._phase == "idle":
            self._decided = "undecided"
        self._phase = record.gate_phase

    def _ended_t(self) -> float:
        """When the session ended (s, the session's clock): its last control tick's start, or
        its last sample's time without one."""
        if self.figures.tick_starts:
            return self.figures.tick_starts[-1] - self.t0
        return self._last_t

    def _movement(self, end: float | None) -> dict:
        """The movement under way, ended at ``end`` (s, the session's clock; None: still
        under way when the session ended), for the JSON (``taken`` is added by
        :meth:`report`)."""
        return {"start": self._movement_start, "end": end, "decision": self._decided,
                "handover_t": self._handover_t if self._decided == "handover" else None,
                "max_hand_from_rest_m": self._movement_away}

    # The control loop ---------------------------------------------------------------------
    def run(self, duration_s: float | None = None, should_stop=None,
            first_sample_timeout_s: float | None = 5.0) -> str:
        """Control ticks until ``duration_s`` (s) has passed since the first sample reached
        the pipeline, or ``should_stop()`` is true, or no sample has reached it
        ``first_sample_timeout_s`` (s; None: no bound) after the loop began (the stream found,
        silent or every sample dropped). Returns why it ended: ``"duration"``, ``"stopped"``
        or ``"no sample"``."""
        period = 1.0 / self.watchdog.control_hz
        # Everything built so far (models, robot, scene) is moved out of the garbage
        # collector's reach: a full collection over it paused a tick for tens of ms.
        # Both are the process's, not the session's: :meth:`close` gives them back, after
        # the arm is parked, whose ticks need them as much (a notebook or a test process runs
        # on after it); objects the process had frozen before stay frozen (a freeze cannot be
        # undone in part).
        if self._interpreter is None:
            self._interpreter = (sys.getswitchinterval(), gc.get_freeze_count())
        gc.collect()
        gc.freeze()
        # The receiver's thread gets the interpreter back within 1 ms, not Python's 5 ms.
        sys.setswitchinterval(0.001)
        with thread_priority(CONTROL_PRIORITY):
            return self._loop(period, duration_s, should_stop, first_sample_timeout_s)

    def _loop(self, period: float, duration_s, should_stop, first_sample_timeout_s) -> str:
        # The first deadline is the first one ahead (setting up and resolving the stream took
        # time since t0).
        began = pylsl.local_clock() - self.t0
        k = int(math.ceil(began / period))
        while True:
            deadline = self.t0 + k * period
            sleep_until(deadline)
            start = pylsl.local_clock()
            self.figures.tick_starts.append(start)
            now = start - self.t0
            ended = self._ended(now, began, duration_s, first_sample_timeout_s)
            if ended is not None:
                return ended
            if should_stop is not None and should_stop():
                return "stopped"
            self._commanded = None
            self._tick(now, start, deadline)
            end = pylsl.local_clock()
            commanded = end if self._commanded is None else self._commanded
            self.figures.tick_lateness.append(start - deadline)
            self.figures.tick_work.append(end - start)
            self.figures.tick_command.append(commanded - start)
            # A tick that overran: the next tick is the latest deadline's that has passed, at
            # once (late, it can still command before the deadline after it); each deadline
            # before that one, passed with no command at all, is a miss.
            ahead = max(k + 1, int(math.floor((pylsl.local_clock() - self.t0) / period)))
            if ahead > k + 1:
                self.figures.skips[len(self.figures.tick_work) - 1] = ahead - (k + 1)
            k = ahead

    def _ended(self, now: float, began: float, duration_s, first_sample_timeout_s) -> str | None:
        """Why the session ends at ``now`` (session clock, s; the loop began at ``began``):
        ``"duration"`` once ``duration_s`` has passed since the first sample, ``"no sample"``
        once ``first_sample_timeout_s`` has passed since ``began`` with none; else None."""
        first = self.first_sample_t
        if first is None:
            waited = now - began
            timed_out = first_sample_timeout_s is not None and waited >= first_sample_timeout_s
            return "no sample" if timed_out else None
        if duration_s is not None and now - first >= duration_s:
            return "duration"
        return None

    def _tick(self, now: float, wall: float, deadline: float) -> None:
        with self.lock:
            if self._last_sample_wall is None or self._wrist is None:
                return
            silent = wall - self._last_sample_wall
            # Samples that arrive with no usable wrist: the pipeline coasts over them, and its
            # gate lets go after the model's stream timeout.
            unseen = wall - self._last_measured_wall
            timeout = self.follower.model.gate.stream_timeout_s
            if silent > self.watchdog.hold_s and not self._stalled:
                self._stalled = True
                self.fault("stream stalled", f"no current sample for "
                                             f"{1e3 * self.watchdog.hold_s:.0f} "
                                             "ms: the hand holds")
            elif unseen > timeout and not (self._unseen or self._stalled or self._rested):
                self._unseen = True
                self.fault("wrist missing", f"samples arrive, none with a usable wrist for "
                                            f"{timeout:g} s: the gate lets go")
            if unseen > self.watchdog.rest_s and not self._rested:
                self._rested = True
                self._reset_pipeline()
                what = "current sample" if silent > self.watchdog.rest_s else "usable wrist"
                reset = self.fault("stream lost", f"no {what} for {self.watchdog.rest_s:g} s: "
                                                  "back to rest, gate reset")
                self._end_movement(reset)
            # No measured wrist (no sample, or samples without one) for longer than a
            # command is fresh: the hand holds instead of following the filter's coasting
            # prediction toward where the person's hand may be.
            hold = self.watchdog.command_fresh_s < unseen <= self.watchdog.rest_s
            wrist = self._wrist
        # The control itself under the lock (it reads the pipeline's command, the pipeline
        # reads its target), the simulated world's physics outside it (a sample that arrives
        # meanwhile is stepped at once, not after the tick) and only until PHYSICS_RESERVE_S
        # before the next deadline: the rest waits for the next tick, not its command.
        self.follower.live_command(wrist, hold=hold, guard=self.lock)
        stop_physics = deadline + 1.0 / self.watchdog.control_hz - PHYSICS_RESERVE_S
        with thread_priority(PHYSICS_PRIORITY):
            lag = self.follower.catch_up(now, lambda: pylsl.local_clock() > stop_physics)
        self.figures.world_lag.append(lag)
        behind = lag > WORLD_BEHIND_S
        if behind and not self._behind:
            self.fault("world behind", f"the simulated world lags the clock by more than "
                                       f"{1e3 * WORLD_BEHIND_S:.0f} ms: its physics does not "
                                       "keep up on this machine")
        self._behind = behind
        with self.lock:
            scene = getattr(self.follower, "scene", None)
            if scene is not None and self._phase != "idle":
                away = float(np.linalg.norm(scene.robot.hand_position()
                                            - self.follower.controller.rest_position))
                self._movement_away = max(self._movement_away, away)
            if scene is not None:
                taken = scene.robot_grip is not None and scene.person_grip is None
                if taken and not self._taken:
                    self.figures.transfers.append(now)
                self._taken = taken

    def park(self, timeout_s: float = PARK_S) -> bool | None:
        """After the session (the receiver stopped: no sample can engage it again), the
        pipeline reset and the robot's hand sent back to rest, or a taken object carried
        back, one control tick at each deadline until it is parked (:func:`_parked`), at most
        ``timeout_s`` (s): a session stopped mid-reach (its duration, Ctrl-C, SIGTERM) does
        not leave the arm out toward the person. An object both hands hold is not a parked
        arm: the ticks go on under the embodiment's rules (the person lets go once the robot
        has held it ``release_after_s``, then the robot carries it back). Returns whether it
        got there; None without a robot or when no sample with a usable wrist (measured,
        within ``wrist_range_m`` of the handover point) reached the pipeline. A second Ctrl-C
        ends it where the arm is."""
        controller = getattr(self.follower, "controller", None)
        if controller is None or self._wrist is None:
            return None
        period = 1.0 / self.watchdog.control_hz
        with self.lock:
            self._reset_pipeline()
        start = pylsl.local_clock()
        if self.tracer is not None:
            self.tracer.event(start - self.t0, "session over: the hand goes back to rest",
                              level="INFO")
        try:
            for k in range(1, int(math.ceil(timeout_s / period)) + 1):
                sleep_until(start + k * period)
                self.follower.live_command(self._wrist, hold=False, guard=self.lock)
                self.follower.catch_up(pylsl.local_clock() - self.t0)
                if _parked(self.follower):
                    return True
        except KeyboardInterrupt:
            print("stopped again: the arm is left where it is", file=sys.stderr)
        return False

    def _thresholds(self, t: float) -> None:
        if self.tracer is not None:
            recognizer = self.follower.model.recognizer
            self.tracer.thresholds(t, recognizer.upper, recognizer.lower)

    def close(self) -> None:
        """The recording closed, the thresholds traced at the end, and the interpreter's
        switch interval and garbage collector given back as :meth:`run` found them."""
        if self._interpreter is not None:
            switch_interval, frozen_before = self._interpreter
            self._interpreter = None
            sys.setswitchinterval(switch_interval)
            if not frozen_before:
                gc.unfreeze()
        if self.recorder is not None:
            self.recorder.close()
        if self._last_t is not None:
            self._thresholds(self._last_t)

    # The report ---------------------------------------------------------------------------
    def report(self, receiver) -> dict:
        """The live JSON (see :mod:`sim.commands.live`)."""
        periods = np.diff(np.asarray(self.figures.tick_starts))
        period = 1.0 / self.watchdog.control_hz
        misses, overruns = _misses_and_overruns(self.figures, period)
        monitor = getattr(self.follower, "monitor", None)
        if monitor is not None:
            self.follower.end_trial()
        movements = list(self.figures.movements)
        if self._phase != "idle" and self._movement_start is not None:
            movements.append(self._movement(None))
        sim = getattr(self.follower, "scene", None) is not None
        for movement in movements:
            end = movement["end"] if movement["end"] is not None else math.inf
            movement["taken"] = sim and any(movement["start"] <= t <= end + 0.5
                                            for t in self.figures.transfers)
            if not sim:
                movement["max_hand_from_rest_m"] = None
        return {
            "samples": {"received": receiver.received, "lost": receiver.lost,
                        "backward": receiver.backward, "dropped": receiver.dropped,
                        "not_recorded": 0 if self.recorder is None else self.recorder.skipped,
                        "rate_hz": receiver.rate_hz,
                        "measured_rate_hz": receiver.measured_rate_hz,
                        "unit": receiver.layout.unit,
                        "channels": [receiver.layout.labels[i] for i in receiver.layout.indices]},
            "latency_ms": _quantiles_ms(self.figures.latencies),
            "tick_period_ms": _quantiles_ms(periods),
            "tick_start_lateness_ms": _quantiles_ms(self.figures.tick_lateness),
            "tick_work_ms": _quantiles_ms(self.figures.tick_work),
            "tick_command_ms": _quantiles_ms(self.figures.tick_command),
            "world_lag_ms": _quantiles_ms(self.figures.world_lag),
            "session_start_lsl_s": self.t0,
            "ticks": len(self.figures.tick_starts), "deadline_misses": misses,
            "skipped_deadlines": sum(self.figures.skips.values()), "overruns": overruns,
            "missed_ticks": _missed_ticks(self.figures, period, t0=self.t0),
            "scheduling": self.scheduling, "session_cpu": self.session_cpu,
            "budget_ms": {"per_sample": 1e3 / receiver.rate_hz if receiver.rate_hz else None,
                          "per_tick": 1e3 / self.watchdog.control_hz},
            "faults": self.figures.faults,
            "transfers": list(self.figures.transfers),
            "movements": movements,
            # A session no sample reached has nothing to judge (not a placement stayed).
            "outcome": (None if monitor is None or self._last_sample_wall is None
                        else _session_outcome(monitor, movements, self._ended_t())),
            "transfer_time": (None if monitor is None or math.isnan(monitor.transfer_t)
                              else monitor.transfer_t),
            "contact_time": (None if monitor is None or math.isnan(monitor.contact_t)
                             else monitor.contact_t),
            "drop_time": (None if monitor is None or math.isnan(monitor.drop_t)
                          else monitor.drop_t),
            "back_offs": None if monitor is None else monitor.back_offs,
            "closest_hands_m": (None if monitor is None or not math.isfinite(monitor.closest_m)
                                else monitor.closest_m),
            "max_hand_from_rest_m": None if monitor is None else monitor.max_from_rest_m,
            "gate_phases": list(PHASES),
        }

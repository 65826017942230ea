"""The consumer's side of the stream: resolve it, read its layout, pull every sample as it
arrives, map it into the model's task frame, and survive a sender that vanishes.

:class:`WristReceiver` runs in a thread of its own: ``pull_sample`` returns a sample as soon as
it arrives, and the callback (the pipeline step) runs on it at once, so that the
stream-to-command latency is the transport's and the pipeline's, not a polling period's. The
inlet synchronises clocks (``proc_clocksync``, LSL's timestamps corrected to this machine's
clock) but does not smooth them (``proc_dejitter`` would distort the filter's ``dt`` and the
measured latency); ``time_correction()`` and ``flush()`` before the loop drop the burst that
clock synchronisation delivers first. The clock offset is waited for over three of liblsl's
measurements (:data:`CLOCK_SYNC_S`): a sender held up while the first one ran is connected
at the next, not refused. A vanished sender (``pylsl.util.LostError``) is a fault:
the receiver looks for the name again, with one of liblsl's continuous resolvers
(:func:`sim.live.lsl.resolve_named`), until a sender is back (the same one or a restarted one)
and resumes.

A sample whose timestamp cannot be trusted is dropped before the pipeline sees it: a
non-finite one, or one more than ``max_age_s`` (:data:`MAX_SAMPLE_AGE_S`) before or after this
machine's clock (a backlog delivered late, a sender stamping with a clock of its own): its
position is where the hand *was*, and moving the robot toward it is driving on old state. The
first of each run of such samples is reported (``stale samples``); the session's watchdog then
sees no sample and holds the hand, reports the stall and sends it back to rest, as for a
stream that went silent.

Positions: the wrist channels (by label, or the first three position channels) times the
declared unit's metres, then ``capture2task`` (a rigid transform, the lab's calibration,
:func:`sim.robot.frames.read_calibration`) into the model's task frame. A wrist not finite, or
exactly at the capture origin (0, 0, 0: how capture SDKs such as Vicon's DataStream give an
occluded marker), is missing. A stream declared in millimetres or centimetres whose wrist
stays within :data:`NEAR_ORIGIN_UNITS` of its unit of the capture origin for its first
:data:`UNIT_CHECK_S` is reported (``unit suspect``): a sender of metres that declares a
smaller unit reads as a hand standing still near the origin, which no gate engages on.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from dynamics.errors import MotorResonanceError

from .lsl import (
    SECOND_SENDER_S,
    StreamLayout,
    StreamNotFound,
    TwinWatch,
    pylsl,
    resolve_named,
    stream_layout,
    twin_note,
)

__all__ = ["WristReceiver", "MAX_SAMPLE_AGE_S", "CLOCK_SYNC_S", "wait_for_clock_offset",
           "failure_text"]

#: A sample stamped further than this (s) before or after this machine's clock is dropped
#: (the latency's p99 is 2 ms, its worst 46 ms on a stall of the machine; docs/live.md).
MAX_SAMPLE_AGE_S = 0.2
#: Samples stamped as the one before are reported once, until none has come for this long (s).
DUPLICATES_QUIET_S = 1.0
#: How long (s) a new connection waits for the sender's clock offset. liblsl measures it in
#: waves of 8 probes 64 ms apart, at least 6 of them answered within 0.64 s, one wave every
#: 2 s: a sender held up for half a second as the first wave ran (a busy machine) answers too
#: few, and the offset comes with the next wave, 2.6 s after the first. The 2 s waited before
#: saw one wave: such a sender, still there, was refused as "vanished while connecting" (one
#: run of the live tests in 12 here; every time for a sender stopped for 1 s as the receiver
#: connected). 5 s sees three.
CLOCK_SYNC_S = 5.0
#: The clock offset is waited for in waits of this long (s), so that Ctrl-C, and a receiver's
#: stop during a reconnection, end the wait at once.
CLOCK_SYNC_POLL_S = 0.1
#: How long (s) one resolve of a lost stream's name waits (it returns as soon as a sender is
#: seen, about 0.5 s after it appears, or at once when the receiver stops).
RECONNECT_RESOLVE_S = 5.0
#: A wrist declared in millimetres or centimetres that stays within this many of its units of
#: the capture origin (1 cm, 10 cm) for :data:`UNIT_CHECK_S` (s) from a connection's first
#: sample is reported: a sender of metres has its wrist a few units from the origin in any
#: lab, and a hand at rest is tens of centimetres from it at least.
NEAR_ORIGIN_UNITS = 10.0
UNIT_CHECK_S = 1.0
#: The stream's rate is measured over a connection's first intervals (their median), at
#: least this many and spanning at least :data:`RATE_CHECK_S` (a burst at connection does
#: not decide it); a nominal rate more than :data:`RATE_TOLERANCE` above it is reported
#: (``rate mismatch``) and lost samples are counted at the measured rate, never above the
#: nominal one (a sender stamping a packet at a time reads as faster than it is).
RATE_CHECK_STEPS = 20
RATE_CHECK_S = 1.0
RATE_TOLERANCE = 0.25


def wait_for_clock_offset(inlet: pylsl.StreamInlet, timeout_s: float | None = None,
                          stopping: Callable[[], bool] | None = None) -> float:
    """The clock offset (s) of ``inlet``'s sender (``time_correction``), waited for up to
    ``timeout_s`` (s; None: :data:`CLOCK_SYNC_S`) in waits of :data:`CLOCK_SYNC_POLL_S`, or
    until ``stopping()`` holds.

    Raises
    ------
    pylsl.util.TimeoutError
        No offset within ``timeout_s``, or ``stopping()`` held.
    pylsl.util.LostError
        The sender vanished.
    """
    deadline = time.monotonic() + (CLOCK_SYNC_S if timeout_s is None else timeout_s)
    while True:
        remaining = deadline - time.monotonic()
        try:
            return inlet.time_correction(timeout=max(0.0, min(remaining, CLOCK_SYNC_POLL_S)))
        except pylsl.util.TimeoutError:
            if remaining <= CLOCK_SYNC_POLL_S or (stopping is not None and stopping()):
                raise


def failure_text(error: BaseException) -> str:
    """One line for an exception that ended a receiver: an ``OSError`` names its file."""
    if isinstance(error, OSError) and error.filename is not None:
        return f"{error.filename}: {error.strerror or error}"
    return f"{type(error).__name__}: {error}"


def no_clock_offset(name: str, info) -> str:
    """What to say of the stream ``name`` (``info``: its resolved info) whose sender, found
    and connected to, gave no clock offset within :data:`CLOCK_SYNC_S`."""
    return (f"the LSL stream {name!r} (source {info.source_id()!r} on "
            f"{info.hostname()!r}) was connected to, but its sender answered none of "
            f"liblsl's clock-offset measurements in {CLOCK_SYNC_S:g} s: a sender held up, "
            "or a firewall that lets its data through but not its time probes (UDP)")


class WristReceiver:
    """Receive a named wrist stream in a thread and hand each sample to ``on_sample``.

    Parameters
    ----------
    name : str
        The LSL stream name.
    on_sample : callable ``(timestamp, position (3,) or None)``
        Called for every sample, on this thread (timestamp: corrected LSL time, s; position in
        the task frame, m; None when the sample is missing).
    on_fault : callable ``(kind, detail)``
        Called on a lost or duplicate stream, a reconnection.
    channels : sequence of three str, optional
        The wrist channels' labels.
    capture2task : sim.robot.frames.RootToTask, optional
        The lab's capture frame to the model's task frame (its ``to_task``).
    resolve_timeout_s, retry_s : float
        How long the first resolve waits (then :class:`sim.live.lsl.StreamNotFound`), and
        how long a lost stream's search waits before looking again at a sender it refused
        (and for a found sender's description).
    give_up : callable ``() -> str or None``, optional
        Ends the first resolve at once when it gives a reason (the error's message), e.g. the
        publisher that was to send the stream has exited (see
        :func:`sim.live.lsl.resolve_named`).
    max_age_s : float
        A sample stamped further than this (s) from this machine's clock, or not finite, is
        dropped (see the module docstring).

    Attributes
    ----------
    layout : StreamLayout
    measured_rate_hz : float or None
        The rate of the connection's first intervals (Hz; :data:`RATE_CHECK_STEPS`,
        :data:`RATE_CHECK_S`).
    received, lost, backward, dropped : int
        Samples received; samples missing from the stream, estimated from the gaps between
        timestamps at the nominal rate (at the rate measured over the first intervals when
        the nominal one is more than :data:`RATE_TOLERANCE` above it), less those dropped
        as stale; samples whose timestamp did not increase; samples
        dropped, their timestamp not finite or further than ``max_age_s`` from this machine's
        clock (counted in ``received``, not handed on).
    """

    def __init__(self, name: str, on_sample: Callable, on_fault: Callable, channels=None,
                 capture2task=None,
                 resolve_timeout_s: float = 5.0, retry_s: float = 0.5, give_up=None,
                 max_age_s: float = MAX_SAMPLE_AGE_S):
        self.name, self.on_sample, self.on_fault = name, on_sample, on_fault
        self.channels, self.capture2task = channels, capture2task
        self.retry_s, self.max_age_s = retry_s, max_age_s
        info, twins = resolve_named(name, resolve_timeout_s, give_up=give_up)
        for twin in twins:
            on_fault("duplicate stream", twin_note(name, twin, info.source_id()))
        # The senders reported as not this session's: never taken for it come back.
        self._reported_twins = {twin.uid() for twin in twins}
        try:
            inlet = self._open(info)
        except pylsl.util.LostError:
            raise StreamNotFound(f"the LSL stream {name!r} vanished while connecting") from None
        except pylsl.util.TimeoutError:
            raise StreamNotFound(no_clock_offset(name, info)) from None
        # A stream that vanished or is refused here leaves no inlet open behind the error: it
        # is closed, and let go of (the error's traceback holds this frame).
        try:
            # The description (channel labels, units) comes with the inlet's full info only.
            full = inlet.info(timeout=resolve_timeout_s)
            layout = stream_layout(full, channels)
        except BaseException as error:
            inlet.close_stream()
            del inlet
            if isinstance(error, (pylsl.util.LostError, pylsl.util.TimeoutError)):
                raise StreamNotFound(f"the LSL stream {name!r} vanished while "
                                     "connecting") from None
            raise
        self.inlet = inlet
        self.layout: StreamLayout = layout
        self.rate_hz = full.nominal_srate()
        self.source_id = full.source_id()
        self._uid = info.uid()
        # A second sender that appears later, or that the resolve above did not list yet,
        # is reported when it is seen.
        self._twins = TwinWatch(name, [info.uid()] + [twin.uid() for twin in twins])
        self.received = self.lost = self.backward = self.dropped = 0
        self._last_t = None
        self.measured_rate_hz, self._early_steps, self._early_span = None, [], 0.0
        self._new_connection()
        self._dropping = False
        self._last_duplicate_t = self._last_back_t = -math.inf
        self._near_origin_since = None
        self._unit_checked = False
        #: The exception a sample's ``on_sample`` raised, which ended the receiver (None).
        self.failure: Exception | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"lsl-{name}", daemon=True)

    @staticmethod
    def _open(info, stopping: Callable[[], bool] | None = None) -> pylsl.StreamInlet:
        """An inlet on ``info``'s stream, its clock offset measured (:func:`wait_for_clock_offset`:
        ``stopping()`` ends the wait) and its backlog dropped; closed again before the error if
        the sender vanishes meanwhile or no offset comes."""
        inlet = pylsl.StreamInlet(info, max_buflen=10, recover=False,
                                  processing_flags=pylsl.proc_clocksync)
        try:
            wait_for_clock_offset(inlet, stopping=stopping)
            inlet.flush()
        except BaseException:
            inlet.close_stream()
            raise
        return inlet

    def start(self) -> WristReceiver:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _position(self, t: float, sample) -> np.ndarray | None:
        """The wrist of ``sample`` (stamped ``t``, s) in the task frame (3,) (m), or None
        when it is missing (not finite, or exactly at the capture origin)."""
        values = np.asarray([sample[i] for i in self.layout.indices], dtype=float)
        if not np.all(np.isfinite(values)) or not np.any(values):
            return None
        self._check_unit(t, values)
        position = self.layout.scale * values
        return self.capture2task.to_task(position) if self.capture2task is not None \
            else position

    def _check_unit(self, t: float, values: np.ndarray) -> None:
        """Report once a wrist in a unit smaller than metres that has stayed within
        :data:`NEAR_ORIGIN_UNITS` of its unit of the capture origin (``values`` (3,), the
        sample's, in the declared unit) for :data:`UNIT_CHECK_S` since the connection's
        first wrist; settled by the first wrist further away."""
        if self._unit_checked or self.layout.scale >= 1.0:
            return
        if float(np.linalg.norm(values)) >= NEAR_ORIGIN_UNITS:
            self._unit_checked = True
        elif self._near_origin_since is None:
            self._near_origin_since = t
        elif t - self._near_origin_since >= UNIT_CHECK_S:
            self._unit_checked = True
            unit = self.layout.unit
            self.on_fault("unit suspect", f"the wrist has stayed within {NEAR_ORIGIN_UNITS:g} "
                                          f"{unit} of the capture origin for "
                                          f"{UNIT_CHECK_S:g} s: does the sender send metres "
                                          f"as {unit}? (read as a hand at rest: the robot "
                                          "stays)")

    def _new_connection(self) -> None:
        """A connection's own counting state: its rate not measured yet, no stale sample
        dropped since its last sample counted (the connection before counted to its end)."""
        self._measure_rate()
        self.measured_rate_hz = None
        self._stale_since = 0

    def _count(self, t: float) -> None:
        """Count the sample stamped ``t`` (s): received, not increasing, the samples lost
        before it (the gap at the stream's rate, less the samples dropped as stale in it:
        each sample is counted once); the first of each run of samples stamped as the one
        before is reported (``duplicate samples``: the pipeline drops them; a sender pushing
        each twice), and of each run of samples stamped before it (``clock back``)."""
        self.received += 1
        if self._last_t is not None:
            step = t - self._last_t
            if step <= 0.0:
                self.backward += 1
            else:
                self._gap(step, self._stale_since)
            if step == 0.0:
                self._duplicate(t)
            elif step < 0.0:
                self._went_back(t, -step)
        self._stale_since = 0
        self._last_t = t

    def _gap(self, step: float, stale: int) -> None:
        """An interval of ``step`` (s) between samples, ``stale`` dropped within it: the
        samples lost in it, at the rate measured over the connection's first intervals
        (counted once it is, for those too)."""
        if self.rate_hz <= 0:
            return
        if self.measured_rate_hz is None:
            self._early_steps.append((step, stale))
            self._early_span += step
            if len(self._early_steps) >= RATE_CHECK_STEPS and self._early_span >= RATE_CHECK_S:
                self._measure_rate()
            return
        rate = self.measured_rate_hz
        if self.rate_hz / rate - 1.0 <= RATE_TOLERANCE:
            rate = self.rate_hz
        if step > 1.5 / rate:
            self.lost += max(0, int(round(step * rate)) - 1 - stale)

    def _measure_rate(self) -> None:
        """The connection's rate from its first intervals (so far: also when it ends before
        :data:`RATE_CHECK_S`), reported when the nominal one is above it, and the samples lost
        in those intervals counted."""
        early, self._early_steps, self._early_span = self._early_steps, [], 0.0
        if not early:  # measured already (or no interval yet, or no nominal rate)
            return
        # The median interval's (a gap does not move it; a sender stamping a packet at a
        # time reads as faster than it is, and is counted at its nominal rate then).
        measured = 1.0 / float(np.median([step for step, _ in early]))
        self.measured_rate_hz = measured
        if self.rate_hz / measured - 1.0 > RATE_TOLERANCE:
            self.on_fault("rate mismatch", f"{self.name!r} declares {self.rate_hz:g} Hz, "
                                           f"sends {measured:.0f} Hz: samples lost are "
                                           "counted at the rate it sends")
        for step, stale in early:
            self._gap(step, stale)

    def _went_back(self, t: float, back: float) -> None:
        """A sample stamped ``t`` (s), ``back`` (s) before the one before it: reported unless
        another was less than :data:`DUPLICATES_QUIET_S` before it. The pipeline drops the
        samples not after the last one it used, or restarts its filter on a clock gone back
        by more than its tolerance (50 ms: ``clock restart``)."""
        if t - self._last_back_t > DUPLICATES_QUIET_S:
            self.on_fault("clock back", f"a sample stamped {1e3 * back:.0f} ms before the one "
                                        "before it: the sender's clock went back (the "
                                        "pipeline drops the samples not after the last it "
                                        "used; back by more than 50 ms, it restarts)")
        self._last_back_t = t

    def _duplicate(self, t: float) -> None:
        """A sample stamped ``t`` (s) as the one before it: reported unless another was less
        than :data:`DUPLICATES_QUIET_S` before it (one report for a sender that pushes each
        sample twice)."""
        if t - self._last_duplicate_t > DUPLICATES_QUIET_S:
            self.on_fault("duplicate samples", f"a sample stamped {t!r}, as the one before it: "
                                               "dropped by the pipeline, as is each one after "
                                               "it stamped so")
        self._last_duplicate_t = t

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                sample, t = self.inlet.pull_sample(timeout=0.05)
            except pylsl.util.LostError:
                self.on_fault("stream lost", f"the sender of {self.name!r} vanished")
                self._reconnect()
                continue
            for twin in self._twins.new_twins():
                self._reported_twins.add(twin.uid())
                self.on_fault("duplicate stream", twin_note(self.name, twin, self.source_id))
            if sample is None:
                continue
            if not self._trusted(t):
                continue
            self._count(t)
            try:
                self.on_sample(t, self._position(t, sample))
            except Exception as error:
                # A sample the session could not take (its recording's disk full, a fault of
                # its own): the receiver ends on it and says why (``failure``), where its
                # thread died with a traceback and the session read the silence as a stream
                # stalled, then lost.
                self.failure = error
                try:
                    self.on_fault("receiver failed", failure_text(error))
                except Exception:  # the trace on the same full disk: the failure stands
                    pass
                return
        self._measure_rate()  # a connection shorter than the rate's check, counted too

    def _trusted(self, t: float) -> bool:
        """Whether the sample stamped ``t`` (corrected LSL time, s) is current: finite and
        within ``max_age_s`` of this machine's clock; the first of a run that is not is
        reported."""
        age = pylsl.local_clock() - t
        if abs(age) <= self.max_age_s:  # false for NaN
            self._dropping = False
            return True
        self.received += 1
        self.dropped += 1
        self._stale_since += 1
        if not self._dropping:
            self._dropping = True
            when = (f"stamped {t!r}" if not math.isfinite(t) else
                    f"stamped {1e3 * abs(age):.0f} ms {'before' if age > 0 else 'after'} this "
                    f"machine's clock (more than {1e3 * self.max_age_s:.0f} ms)")
            self.on_fault("stale samples", f"a sample {when}: dropped, and every one after it "
                                           "until they are current")
        return False

    def _stopping(self) -> str | None:
        """``give_up()`` for a resolve in this thread: ends it when the receiver stops."""
        return "the receiver stopped" if self._stop.is_set() else None

    def _back_from(self, candidates):
        """Which of the streams found (``pylsl.StreamInfo``) a lost stream's search takes: one
        of the lost stream's source (its sender restarted), else one never reported as
        another sender; None when only such are there (a leftover or a second person's
        sender is not this session's partner come back)."""
        for info in candidates:
            if self.source_id and info.source_id() == self.source_id:
                return info
        return next((info for info in candidates if info.uid() not in self._reported_twins),
                    None)

    def _reconnect(self) -> None:
        """Resolve the name again until a sender is back (:meth:`_back_from`: a stream
        reported as another sender is not taken). Its layout is read afresh (a
        restarted sender may send other channels or units): one the wrist cannot be read
        from is reported once and skipped, and the search goes on. The stream that was lost
        is passed over in the first search only (liblsl may still list it a while after it
        vanished): one that is still there, its connection lost but not its sender, is
        opened again after it."""
        refused = set()
        vanished = self._uid
        waiting_said = offset_said = False
        while not self._stop.is_set():
            try:
                # No wait for a second sender (the session's watch reports one), but where
                # one was reported: the lost stream is then looked for beside it (the
                # resolve returned as soon as either was listed, often the reported one).
                found, others = resolve_named(
                    self.name, RECONNECT_RESOLVE_S, exclude_uid=vanished,
                    give_up=self._stopping,
                    twin_wait_s=SECOND_SENDER_S if self._reported_twins else 0.0)
                # The lost stream is passed over in the first search only, whatever it
                # finds (a second sender always found kept it excluded for ever).
                vanished = None
                candidates = [c for c in (found, *others) if c.uid() not in refused]
                info = self._back_from(candidates)
                if info is None:
                    if candidates and not waiting_said:
                        waiting_said = True
                        sources = ", ".join(repr(c.source_id()) for c in candidates)
                        self.on_fault("duplicate stream", f"only the other sender of "
                                      f"{self.name!r} reported before is there (source "
                                      f"{sources}): not read; waiting for source "
                                      f"{self.source_id!r} or a new sender (restart it)")
                    self._stop.wait(self.retry_s)
                    continue
                inlet = self._open(info, self._stop.is_set)
            except StreamNotFound:
                vanished = None
                continue
            except pylsl.util.LostError:
                # The stream found was gone by the time it was opened.
                continue
            except pylsl.util.TimeoutError:
                # No clock offset (or the receiver stops): said once, and looked for again.
                if not self._stop.is_set() and not offset_said:
                    offset_said = True
                    self.on_fault("stream lost", f"{no_clock_offset(self.name, info)}: not "
                                                 "read; looking for it again")
                continue
            try:
                full = inlet.info(timeout=self.retry_s)
                layout = stream_layout(full, self.channels)
            except (pylsl.util.LostError, pylsl.util.TimeoutError):
                # Gone before its description came: the inlet is not left open.
                inlet.close_stream()
                continue
            except MotorResonanceError as error:
                refused.add(info.uid())
                self._twins.known.add(info.uid())
                self.on_fault("stream refused", f"{self.name!r} is back from source "
                                                f"{info.source_id()!r}, but {error}: not read")
                inlet.close_stream()
                continue
            self._twins.known.add(info.uid())
            changed = layout != self.layout
            self.inlet, self.layout = inlet, layout
            self.rate_hz, self.source_id = full.nominal_srate(), full.source_id()
            self._uid = info.uid()
            self._last_t = None
            self._new_connection()
            self._near_origin_since, self._unit_checked = None, False
            wrist = ", ".join(layout.labels[i] for i in layout.indices)
            self.on_fault("stream back", f"{self.name!r} from source {info.source_id()!r}"
                          + (f", now read as channels {wrist} in {layout.unit}" if changed
                             else ""))
            return

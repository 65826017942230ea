"""``resonance human``: a person's wrist published as an LSL stream, as the paper's lab streamed
its motion capture.

The samples are those of recorded trials (played back to back, with the rest between them) or
of fresh synthetic motions from the project's generator; a *session* is the paper's HRI
sequence (its Fig. 6): the person places the object, rests, picks it up again, brings it back,
rests, and hands it over. Each sample is pushed at its deadline, ``t0 + (t_k - t_first)`` on
LSL's clock, and stamped with it: the recording's clock offset to LSL's. ``--rate`` resamples
(linearly, rows absent bridged; a sample whose nearest recorded one is missing stays missing);
``--loop`` repeats, the hand brought back to where it began at the end of each lap, the
timestamps running on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sim.data.sessions import rest_between

from .lsl import pylsl, wrist_stream_info

__all__ = ["WristStream", "trials_stream", "synthetic_stream", "publish"]

#: The paper's session, in seconds: the person rests with the object set down (letting go
#: after 0.3 s, taking it back 0.5 s later), brings it back, rests, hands it over, and holds.
SESSION_TIMES_S = {"after_place": 1.5, "carry_back": 1.0, "before_handover": 1.0,
                   "after_handover": 3.0}
#: Between trials played back to back (s): still, moving to the next start, still.
GAP_TIMES_S = (0.5, 1.0, 0.5)


@dataclass(frozen=True, eq=False)
class WristStream:
    """Samples to publish: ``t (n,)`` (s, any origin, increasing) and ``positions (n, 3)``
    (m, NaN where missing)."""

    t: np.ndarray
    positions: np.ndarray

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t)))

    def resampled(self, rate_hz: float) -> WristStream:
        """At ``rate_hz``: linear interpolation of the measured samples; where the nearest
        recorded sample is missing, missing."""
        t = self.t[0] + np.arange(int(np.floor((self.t[-1] - self.t[0]) * rate_hz)) + 1) \
            / rate_hz
        ok = np.all(np.isfinite(self.positions), axis=1)
        positions = np.column_stack([np.interp(t, self.t[ok], self.positions[ok, i])
                                     for i in range(3)])
        after = np.clip(np.searchsorted(self.t, t), 1, self.t.size - 1)
        nearest = np.where(t - self.t[after - 1] <= self.t[after] - t, after - 1, after)
        positions[~ok[nearest]] = np.nan
        return WristStream(t, positions)


def _last_measured(positions: np.ndarray) -> np.ndarray:
    return positions[np.flatnonzero(np.all(np.isfinite(positions), axis=1))[-1]]


def _first_measured(positions: np.ndarray) -> np.ndarray:
    return positions[np.flatnonzero(np.all(np.isfinite(positions), axis=1))[0]]


def _join(pieces: list[np.ndarray], dt: float) -> WristStream:
    positions = np.vstack(pieces)
    return WristStream(dt * np.arange(positions.shape[0]), positions)


#: Trials played back to back are at one rate when their median steps are within this
#: fraction of the first's.
SAME_RATE_TOLERANCE = 0.01


def trials_stream(trials, any_rates: bool = False) -> WristStream:
    """The leader tracks of ``trials`` back to back, each at its own times (a gap of absent
    rows stays a gap, as the capture had it), with :data:`GAP_TIMES_S` of rest between them
    at the first trial's rate; ``any_rates``: trials at different rates are joined too (for
    a stream resampled after, :meth:`WristStream.resampled`).

    Raises
    ------
    DataError
        Without ``any_rates``, trials at different rates (a stream declares one: give
        ``--rate``), naming the first that differs.
    """
    from dynamics.errors import DataError

    dt = float(np.median(np.diff(trials[0].t)))
    times, pieces = [], []
    for k, trial in enumerate(trials):
        step = float(np.median(np.diff(trial.t)))
        if not any_rates and abs(step - dt) > SAME_RATE_TOLERANCE * dt:
            raise DataError(f"recorded at {1.0 / step:.4g} Hz, the first trial at "
                            f"{1.0 / dt:.4g} Hz: one stream has one rate (give --rate to "
                            "resample them all)", trial.where, field="t")
        if k:
            before, move, after = (int(round(s / dt)) for s in GAP_TIMES_S)
            rest = rest_between(_last_measured(pieces[-1]), _first_measured(trial.leader),
                                before, move, after)
            times.append(times[-1][-1] + dt * np.arange(1, rest.shape[0] + 1))
            pieces.append(rest)
        start = times[-1][-1] + dt if times else 0.0
        times.append(start + trial.t - trial.t[0])
        pieces.append(trial.leader)
    return WristStream(np.concatenate(times), np.vstack(pieces))


def synthetic_stream(kind: str, seed: int) -> WristStream:
    """Fresh motions of a new synthetic partner (``seed``): ``handover``, ``place`` or the
    paper's ``session`` (see the module docstring)."""
    from sim.data.synthetic.generate import synthesize_dataset

    trials, _, _ = synthesize_dataset(seed, n_dyads=1, trials_per_label=1)
    by_label = {trial.label: trial for trial in trials}
    dt = float(np.median(np.diff(trials[0].t)))
    if kind in by_label:
        return _join([by_label[kind].leader, np.tile(_last_measured(by_label[kind].leader),
                                                     (int(3.0 / dt), 1))], dt)
    if kind != "session":
        raise ValueError(f"unknown synthetic stream {kind!r}")
    place, handover = by_label["place"].leader, by_label["handover"].leader
    n = {key: int(round(value / dt)) for key, value in SESSION_TIMES_S.items()}
    set_down = _last_measured(place)
    pieces = [place,
              rest_between(set_down, _first_measured(place), n["after_place"],
                           n["carry_back"], 0),
              rest_between(_first_measured(place), _first_measured(handover), 0,
                           n["before_handover"], 0),
              handover,
              np.tile(_last_measured(handover), (n["after_handover"], 1))]
    return _join(pieces, dt)


#: After a consumer has subscribed, the publisher waits this long (s) before the first sample,
#: so that the consumer's clock synchronisation and flush do not drop the session's start.
SETTLE_S = 1.0

#: After the last sample, the outlet stays this long (s) before it is destroyed, so that its
#: consumers receive every sample and liblsl's send threads are idle when it goes. Destroyed
#: at once on a loaded machine, the last sample was lost in half the runs, and liblsl 1.18 can
#: crash destroying an outlet it is still serving (a segfault in ``lsl_destroy_outlet``;
#: sccn/liblsl#218); docs/live.md has the counts.
DRAIN_S = 0.25


def _looped(stream: WristStream) -> WristStream:
    """``stream`` with the hand brought back to where it began (:data:`GAP_TIMES_S`), so that
    laps join without a jump."""
    dt = 1.0 / stream.rate_hz
    before, move, after = (int(round(s / dt)) for s in GAP_TIMES_S)
    back = rest_between(_last_measured(stream.positions), _first_measured(stream.positions),
                        before, move, after)
    # The stream's own times kept (a gap of absent rows stays one), the way back after them.
    return WristStream(np.concatenate([stream.t, stream.t[-1] + dt * np.arange(1, back.shape[0]
                                                                             + 1)]),
                       np.vstack([stream.positions, back]))


def publish(stream: WristStream, name: str, source_id: str, loop: bool = False,
            stop=None, on_sample=None, wait_s: float = 0.0) -> int:
    """Push ``stream`` on an LSL outlet named ``name``, each sample at its deadline and
    stamped with it; returns the number of samples pushed. With ``wait_s`` it first waits up
    to that long for a consumer (then :data:`SETTLE_S` more). ``stop()`` (optional) ends it
    early; ``on_sample(k, timestamp)`` is called after each push. The outlet outlives the
    last sample by :data:`DRAIN_S` while it has consumers."""
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, stream.rate_hz, source_id))
    try:
        if wait_s > 0.0 and outlet.wait_for_consumers(wait_s):
            time.sleep(SETTLE_S)
        return _push_all(outlet, _looped(stream) if loop else stream, loop, stop, on_sample)
    finally:
        if outlet.have_consumers():
            time.sleep(DRAIN_S)
        del outlet  # destroyed here, with nothing left in flight


def _push_all(outlet, stream: WristStream, loop: bool, stop, on_sample) -> int:
    """:func:`publish`'s samples, each at its deadline (laps of ``stream`` with ``loop``)."""
    span = stream.t[-1] - stream.t[0] + 1.0 / stream.rate_hz
    start = pylsl.local_clock() + 0.05
    pushed = 0
    lap = 0
    while True:
        for t, sample in zip(stream.t, stream.positions, strict=True):
            deadline = start + lap * span + (t - stream.t[0])
            while True:
                remaining = deadline - pylsl.local_clock()
                if remaining <= 0.0:
                    break
                time.sleep(min(remaining, 0.002))
            if stop is not None and stop():
                return pushed
            outlet.push_sample(sample.astype(np.float32).tolist(), deadline)
            pushed += 1
            if on_sample is not None:
                on_sample(pushed, deadline)
        lap += 1
        if not loop:
            return pushed

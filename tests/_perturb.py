"""Leader streams for the robustness properties (issue 14): shipped trials and motion-free
streams, perturbed as a motion-capture stream can be; plain functions and Hypothesis
strategies, shared by ``test_robustness.py`` and ``robustness_envelope.py``.

A stream is ``(t (n,), samples (n, 3))``: times (s) in arrival order, not necessarily
increasing, and positions (m), NaN where missing. A perturbation is a tuple ``(kind,
*parameters)`` of plain numbers, so that a shrunk failure reads, and is kept, as an explicit
``@example``; :func:`perturb` applies a list of them in order.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

#: The held-out dyads of the tests' models (``_support.TEST_SUBJECTS``).
HELD_OUT = ("dyad07", "dyad08")
#: Extreme finite coordinates (m): the largest double, its negation, the smallest positive
#: normal, huge and tiny values.
EXTREMES = (1.7976931348623157e308, -1.7976931348623157e308, 1e300, -1e300, 2.2250738585072014e-308,
            1e-300, 1e15, -1e15)


def trial_stream(trial) -> tuple[np.ndarray, np.ndarray]:
    """A recorded trial's raw leader stream."""
    return np.array(trial.t, dtype=float), np.array(trial.leader, dtype=float)


def still_stream(position, duration_s=3.0, rate_hz=120.0, noise_m=0.0008, seed=0):
    """A hand at rest at ``position (3,)`` (m) with marker noise: no motion at all."""
    n = int(round(duration_s * rate_hz))
    rng = np.random.default_rng(seed)
    return np.arange(n) / rate_hz, np.asarray(position, float) + rng.normal(0, noise_m, (n, 3))


def away_stream(start, goal, speed_m_s=0.5, duration_s=3.0, rate_hz=120.0, noise_m=0.0008,
                seed=0):
    """A hand moving from ``start (3,)`` straight away from ``goal (3,)`` (the handover point)
    at ``speed_m_s`` after a 0.5 s rest, with marker noise: no motion toward the goal."""
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    start = np.asarray(start, float)
    away = start - np.asarray(goal, float)
    away /= max(np.linalg.norm(away), 1e-9)
    # A minimum-jerk move of the given peak speed, as a hand moves.
    length = speed_m_s * (duration_s - 0.5) / 1.875
    s = np.clip((t - 0.5) / (duration_s - 0.5), 0.0, 1.0)
    profile = 10 * s**3 - 15 * s**4 + 6 * s**5
    rng = np.random.default_rng(seed)
    return t, start + length * profile[:, None] * away + rng.normal(0, noise_m, (n, 3))


def _span(n, start_frac, length_frac):
    first = min(int(start_frac * n), n - 1)
    last = min(n, first + max(1, int(round(length_frac * n))))
    return first, last


def _resample(t, x, rate_hz, jitter, seed):
    """The same motion sampled at ``rate_hz`` with timing jitter (a fraction of the period),
    each sample taken where the hand was at its own timestamp (missing where the recording
    was)."""
    period = 1.0 / rate_hz
    n = max(2, int((t[-1] - t[0]) / period))
    rng = np.random.default_rng(seed)
    new_t = t[0] + period * (np.arange(n) + jitter * rng.uniform(-0.5, 0.5, n))
    new_t = np.clip(np.sort(new_t), t[0], t[-1])
    # Linear interpolation of each axis; a sample between a missing one stays missing.
    missing = ~np.all(np.isfinite(x), axis=1)
    out = np.column_stack([np.interp(new_t, t, np.where(missing, 0.0, x[:, i]))
                           for i in range(3)])
    gone = np.interp(new_t, t, missing.astype(float)) > 0
    out[gone] = np.nan
    # Between two extreme values the interpolation can overflow: a stream carries finite
    # numbers only.
    largest = np.finfo(float).max
    return new_t, np.clip(out, -largest, largest)


def perturb(stream, perturbations):
    """Apply ``perturbations`` (tuples, see the module docstring) in order to ``stream``."""
    t, x = np.array(stream[0], float), np.array(stream[1], float)
    for kind, *p in perturbations:
        n = t.size
        if n < 2:
            break
        if kind == "nan":                     # a burst of missing samples (1.0: everything)
            first, last = _span(n, p[0], p[1])
            x[first:last] = np.nan
        elif kind == "outliers":              # samples displaced by up to metres
            first, last = _span(n, p[0], p[1] / n)
            x[first:last] = x[first:last] + np.asarray(p[2:5])
        elif kind == "duplicates":            # samples delivered twice, same timestamp
            first, last = _span(n, p[0], p[1] / n)
            index = np.r_[np.arange(last), np.arange(first, last), np.arange(last, n)]
            t, x = t[index], x[index]
        elif kind == "out_of_order":          # neighbours delivered swapped
            first, last = _span(n, p[0], p[1] / n)
            index = np.arange(n)
            for k in range(first, last - 1, 2):
                index[k], index[k + 1] = index[k + 1], index[k]
            t, x = t[index], x[index]
        elif kind == "rate":                  # another rate, with timing jitter
            t, x = _resample(t, x, p[0], p[1], int(p[2]))
        elif kind == "offset":                # the sender's clock starts anywhere
            t = t + p[0]
        elif kind == "jump":                  # the clock jumps (forward or back) mid-stream
            first, _ = _span(n, p[0], 0.0)
            t = np.r_[t[:first], t[first:] + p[1]]
        elif kind == "stop":                  # the stream stops for a while, then restarts
            # At least the first sample stays: a stream, however short.
            first, last = _span(n, p[0], p[1] / max(abs(t[-1] - t[0]), 1e-9))
            first = max(first, 1)
            keep = np.r_[np.arange(first), np.arange(last, n)]
            if p[2]:                          # ... with the sender's clock restarted at 0
                t = np.r_[t[:first], t[last:] - t[last]] if last < n else t[:first]
                x = np.r_[x[:first], x[last:]]
            else:
                t, x = t[keep], x[keep]
        elif kind == "millimetres":           # a stretch sent in mm by mistake
            first, last = _span(n, p[0], p[1])
            x[first:last] = 1000.0 * x[first:last]
        elif kind == "frozen":                # a marker stuck at one value
            first, last = _span(n, p[0], p[1])
            x[first:last] = x[first]
        elif kind == "extreme":               # extreme finite values
            first, last = _span(n, p[0], p[1] / n)
            x[first:last, int(p[3]) % 3] = p[2]
        elif kind == "noise":                 # marker noise, sd (m)
            x = x + np.random.default_rng(int(p[1])).normal(0.0, p[0], x.shape)
        else:
            raise ValueError(f"unknown perturbation {kind!r}")
    return t, x


# --- Hypothesis strategies ----------------------------------------------------------------

_frac = st.floats(0.0, 1.0)
_offset = st.tuples(*[st.floats(-5.0, 5.0)] * 3)

PERTURBATIONS = st.one_of(
    st.tuples(st.just("nan"), _frac, st.one_of(st.floats(0.0, 1.0), st.just(1.0))),
    st.builds(lambda a, n, o: ("outliers", a, n, *o), _frac, st.integers(1, 30), _offset),
    st.tuples(st.just("duplicates"), _frac, st.integers(1, 20)),
    st.tuples(st.just("out_of_order"), _frac, st.integers(2, 20)),
    st.tuples(st.just("rate"), st.floats(30.0, 360.0), st.floats(0.0, 0.5),
              st.integers(0, 1000)),
    st.tuples(st.just("offset"), st.one_of(st.floats(-1e6, 1e6), st.floats(-1e9, 1e9))),
    st.tuples(st.just("jump"), _frac, st.one_of(st.floats(-100.0, 100.0), st.floats(-1.0, 1.0))),
    st.tuples(st.just("stop"), _frac, st.floats(0.05, 5.0), st.booleans()),
    st.tuples(st.just("millimetres"), _frac, _frac),
    st.tuples(st.just("frozen"), _frac, _frac),
    st.tuples(st.just("extreme"), _frac, st.integers(1, 10), st.sampled_from(EXTREMES),
              st.integers(0, 2)),
    st.tuples(st.just("noise"), st.floats(0.0, 0.05), st.integers(0, 1000)),
)

#: Perturbations that make no motion out of a motionless stream: no displaced samples, no
#: stretch in millimetres, no extreme values (each is the marker, or what is reported as the
#: marker, being somewhere else).
TIMING_AND_GAPS = st.one_of(
    st.tuples(st.just("nan"), _frac, st.floats(0.0, 1.0)),
    st.tuples(st.just("duplicates"), _frac, st.integers(1, 20)),
    st.tuples(st.just("out_of_order"), _frac, st.integers(2, 20)),
    st.tuples(st.just("rate"), st.floats(30.0, 360.0), st.floats(0.0, 0.5),
              st.integers(0, 1000)),
    st.tuples(st.just("offset"), st.floats(-1e6, 1e6)),
    st.tuples(st.just("jump"), _frac, st.floats(-100.0, 100.0)),
    st.tuples(st.just("stop"), _frac, st.floats(0.05, 5.0), st.booleans()),
    st.tuples(st.just("frozen"), _frac, _frac),
    st.tuples(st.just("noise"), st.floats(0.0, 0.003), st.integers(0, 1000)),
    # Single-sample glitches, wherever they go, are not a motion.
    st.builds(lambda a, o: ("outliers", a, 1, *o), _frac, _offset),
)

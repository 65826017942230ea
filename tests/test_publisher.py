"""sim.live.publisher: what ``resonance human`` publishes of recorded trials."""

import numpy as np
import pytest

from dynamics.errors import DataError
from sim.data.recordings import Trial
from sim.live.publisher import GAP_TIMES_S, WristStream, _looped, trials_stream


def _trial(trial_id, t, speed_m_s=0.5):
    leader = np.c_[np.zeros_like(t), speed_m_s * (t - t[0]), np.ones_like(t)]
    return Trial(trial_id, "handover", "p", t, leader)


def test_recorded_times_are_kept_a_gap_stays_a_gap():
    """The stream was rebuilt at the first trial's step, sample after sample: 0.1 s of absent
    rows became one 8.3 ms step of the hand jumping 5 cm (6 m/s), and the stream shrank."""
    t = np.arange(240) / 120.0
    gapped = _trial("gapped", t[(t < 1.0) | (t >= 1.1)])
    stream = trials_stream([gapped])
    np.testing.assert_allclose(stream.t, gapped.t - gapped.t[0])
    steps = np.diff(stream.t)
    speeds = np.linalg.norm(np.diff(stream.positions, axis=0), axis=1) / steps
    assert speeds.max() == pytest.approx(0.5) and steps.max() == pytest.approx(0.1 + 1 / 120)
    # Looped (--loop), the gap stays too, the way back after the recording.
    looped = _looped(stream)
    np.testing.assert_array_equal(looped.t[:stream.t.size], stream.t)
    assert np.all(np.diff(looped.t[stream.t.size - 1:]) == pytest.approx(1 / 120))
    # Back to back: each trial at its own times after the rest between them.
    second = _trial("second", 5.0 + t)
    joined = trials_stream([gapped, second])
    rest = sum(int(round(s * 120)) for s in GAP_TIMES_S)
    assert joined.t.size == gapped.t.size + rest + second.t.size
    np.testing.assert_allclose(np.diff(joined.t[-second.t.size:]), 1 / 120)
    assert np.all(np.diff(joined.t) > 0)


def test_trials_at_two_rates_are_refused_without_a_rate():
    """A 60 Hz trial after a 120 Hz one was played at 120 Hz steps: at twice its speed."""
    fast, slow = _trial("fast", np.arange(240) / 120.0), _trial("slow", np.arange(120) / 60.0)
    with pytest.raises(DataError, match=r"field 't': recorded at 60 Hz, the first trial at "
                                         r"120 Hz: .*give --rate"):
        trials_stream([fast, slow])
    stream = trials_stream([fast, slow], any_rates=True).resampled(120.0)
    # The slow trial's last second, at its own speed.
    speeds = np.linalg.norm(np.diff(stream.positions[-110:], axis=0), axis=1) * 120.0
    np.testing.assert_allclose(speeds, 0.5, rtol=1e-6)


def test_resampling_marks_missing_where_the_nearest_sample_is():
    t = np.arange(10) / 10.0
    positions = np.tile([0.0, 0.0, 1.0], (10, 1))
    positions[5] = np.nan
    # 0.46 s is nearest 0.5 s (missing), 0.54 s too; 0.44 s is nearest 0.4 s (measured): the
    # next sample was taken for the nearest.
    stream = WristStream(t, positions)
    resampled = stream.resampled(50.0)
    missing = resampled.t[np.isnan(resampled.positions).any(axis=1)]
    np.testing.assert_allclose(missing, [0.46, 0.48, 0.5, 0.52, 0.54], atol=1e-9)

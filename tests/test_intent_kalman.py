"""The wrist Kalman filter: exact cases, every error path, properties on random tracks, and the
statistics of the noise fit and the smoother."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from dynamics.errors import DataError, ShapeError
from intent.kalman import (
    EVENTS,
    KalmanConfig,
    KalmanOutput,
    KalmanState,
    estimate_measurement_sd,
    filter_track,
    fit_kalman_config,
    kalman_initial_state,
    kalman_step,
    rts_smooth,
)

RATE_HZ = 120.0
CONFIG = KalmanConfig(accel_sd=3.0, measurement_sd=0.0005)


def uniform_times(n_steps, t0=10.0):
    return t0 + np.arange(n_steps) / RATE_HZ


def reach(t, start, end, onset, duration):
    """A minimum-jerk reach (m) and its velocity (m/s), shapes (n_steps, 3)."""
    tau = np.clip((t - onset) / duration, 0.0, 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    chord = np.asarray(end) - np.asarray(start)
    return start + s[:, None] * chord, ds[:, None] * chord


def run(config, t, positions):
    state, outputs = kalman_initial_state(), []
    for t_k, z_k in zip(t, positions, strict=True):
        state, output = kalman_step(config, state, t_k, z_k)
        outputs.append(output)
    return state, outputs


def test_constant_velocity_track_is_followed_exactly_without_noise():
    t = uniform_times(200)
    velocity = np.array([0.3, -0.2, 0.1])
    positions = velocity * (t - t[0])[:, None] + np.array([0.1, 0.2, 0.8])
    track = filter_track(CONFIG, t, positions)
    assert track.events == ("init",) + ("update",) * 199
    np.testing.assert_allclose(track.velocities[-1], velocity, atol=1e-3)
    np.testing.assert_allclose(track.positions[-1], positions[-1], atol=1e-5)


def test_batch_wrapper_runs_the_same_step(rng):
    t = uniform_times(60)
    positions = rng.normal(0.0, 0.001, (60, 3)) + np.linspace(0, 0.2, 60)[:, None]
    positions[20:25] = np.nan
    state, outputs = run(CONFIG, t, positions)
    track = filter_track(CONFIG, t, positions)
    np.testing.assert_array_equal(track.positions[-1], state.position())
    np.testing.assert_array_equal(track.velocities[-1], state.velocity())
    np.testing.assert_array_equal(track.covariances[-1], state.P)
    assert track.events == tuple(o.event for o in outputs)
    assert track.final_state.n_missing == 5 == track.count("predict")


def test_innovation_and_log_likelihood_match_their_definitions():
    state, _ = kalman_step(CONFIG, kalman_initial_state(), 0.0, [0.0, 0.0, 1.0])
    state, _ = kalman_step(CONFIG, state, 1 / RATE_HZ, [0.001, 0.0, 1.0])
    z = np.array([0.0025, 0.0001, 1.0002])
    new, output = kalman_step(CONFIG, state, 2 / RATE_HZ, z)
    np.testing.assert_allclose(output.innovation, z - output.predicted_position)
    dt = 1 / RATE_HZ
    F = np.eye(9) + dt * np.eye(9, k=3) + dt**2 / 2 * np.eye(9, k=6)
    P_pred = F @ state.P @ F.T
    # Q's position block: q dt^5 / 20 per axis.
    S = P_pred[:3, :3] + (CONFIG.accel_sd**2 * dt**5 / 20 + CONFIG.measurement_sd**2) * np.eye(3)
    np.testing.assert_allclose(output.predicted_position, (F @ state.x)[:3])
    expected = multivariate_normal(np.zeros(3), S).logpdf(output.innovation)
    assert output.log_likelihood == pytest.approx(expected, rel=1e-9)
    d2 = output.innovation @ np.linalg.solve(S, output.innovation)
    assert output.mahalanobis2 == pytest.approx(d2)
    assert new.t == 2 / RATE_HZ and new.t_accepted == new.t


def test_the_per_axis_recursion_is_the_9_by_9_filter(rng):
    # The textbook filter on the full state: x = F x, P = F P F^T + Q, then the Joseph update.
    t = np.cumsum(rng.uniform(0.5, 1.5, 80) / RATE_HZ)
    positions = (0.3 * np.sin(2.0 * t)[:, None] * [1.0, 0.5, -0.2]
                 + rng.normal(0.0, CONFIG.measurement_sd, (80, 3)))
    state, _ = kalman_step(CONFIG, kalman_initial_state(), t[0], positions[0])
    x, P = np.array(state.x), np.array(state.P)
    q, r = CONFIG.accel_sd**2, CONFIG.measurement_sd**2
    H = np.hstack([np.eye(3), np.zeros((3, 6))])
    for t_prev, t_k, z in zip(t[:-1], t[1:], positions[1:], strict=True):
        state, output = kalman_step(CONFIG, state, t_k, z)
        assert output.event == "update"
        dt = t_k - t_prev
        F = np.kron([[1, dt, dt**2 / 2], [0, 1, dt], [0, 0, 1]], np.eye(3))
        Q = q * np.kron([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                         [dt**3 / 6, dt**2 / 2, dt]], np.eye(3))
        x, P = F @ x, F @ P @ F.T + Q
        S = H @ P @ H.T + r * np.eye(3)
        K = P @ H.T @ np.linalg.inv(S)
        assert output.mahalanobis2 == pytest.approx((z - H @ x) @ np.linalg.solve(S, z - H @ x),
                                                    rel=1e-9)
        x = x + K @ (z - H @ x)
        I_KH = np.eye(9) - K @ H
        P = I_KH @ P @ I_KH.T + r * K @ K.T
        np.testing.assert_allclose(state.x, x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(state.P, P, rtol=1e-9, atol=1e-15)


def test_state_and_outputs_are_read_only():
    state, output = kalman_step(CONFIG, kalman_initial_state(), 0.0, np.zeros(3))
    state, output = kalman_step(CONFIG, state, 0.01, np.full(3, 0.001))
    for array in (state.x, state.P, output.innovation, output.predicted_position):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
    track = filter_track(CONFIG, uniform_times(3), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="read-only"):
        track.velocities[0, 0] = 1.0


def test_ten_centimetre_outlier_is_rejected_and_counted():
    t = uniform_times(40)
    positions = np.tile([0.1, -0.3, 0.8], (40, 1))
    positions[25] += [0.0, 0.1, 0.0]
    track = filter_track(CONFIG, t, positions)
    assert track.events[25] == "outlier" and track.count("outlier") == 1
    assert track.events[26] == "update"
    assert track.final_state.n_outliers == 1
    np.testing.assert_allclose(track.positions[25], positions[24], atol=1e-4)
    assert track.mahalanobis2[25] > CONFIG.gate_chi2


def test_duplicate_and_out_of_order_samples_are_dropped_and_counted():
    state, _ = kalman_step(CONFIG, kalman_initial_state(), 1.0, [0.0, 0.0, 1.0])
    state, _ = kalman_step(CONFIG, state, 1.01, [0.001, 0.0, 1.0])
    # Late by up to clock_back_tolerance_s: dropped, the state untouched.
    for t in (1.01, 1.0, 1.01 - 0.9 * CONFIG.clock_back_tolerance_s):
        new, output = kalman_step(CONFIG, state, t, [0.5, 0.5, 0.5])
        assert output.event == "duplicate" and output.innovation is None
        assert math.isnan(output.mahalanobis2)
        np.testing.assert_array_equal(new.x, state.x)
        np.testing.assert_array_equal(new.P, state.P)
        assert new.t == state.t and new.n_duplicates == state.n_duplicates + 1
        state = new
    assert state.n_duplicates == 3 and state.dropped_in_row == 3
    state, output = kalman_step(CONFIG, state, 1.02, [0.002, 0.0, 1.0])
    assert output.event == "update" and state.dropped_in_row == 0


def test_a_clock_that_goes_back_restarts_the_filter_at_the_sample():
    state, _ = run(CONFIG, uniform_times(30, t0=100.0), np.tile([0.1, 0.0, 0.8], (30, 1)))
    z = np.array([0.3, 0.1, 0.9])
    new, output = kalman_step(CONFIG, state, 0.0, z)
    assert output.event == "restart" and new.n_restarts == 1 and new.initialised
    assert new.t == 0.0 and new.t_accepted == 0.0
    np.testing.assert_array_equal(new.position(), z)
    np.testing.assert_array_equal(new.velocity(), np.zeros(3))
    assert new.n_missing == state.n_missing and new.n_duplicates == state.n_duplicates
    # The restarted clock then runs on as usual.
    new, output = kalman_step(CONFIG, new, 1 / RATE_HZ, z)
    assert output.event == "update"
    # A missing sample on a clock gone back leaves the filter waiting for a measurement.
    new, output = kalman_step(CONFIG, state, 0.0, None)
    assert output.event == "restart" and not new.initialised and math.isnan(new.t)


def test_a_clock_that_stands_still_restarts_the_filter():
    state, _ = run(CONFIG, uniform_times(30), np.tile([0.1, 0.0, 0.8], (30, 1)))
    t_frozen = state.t
    events = []
    for _ in range(CONFIG.max_dropped_in_row):
        state, output = kalman_step(CONFIG, state, t_frozen, [0.2, 0.0, 0.8])
        events.append(output.event)
    assert events == ["duplicate"] * (CONFIG.max_dropped_in_row - 1) + ["restart"]
    np.testing.assert_array_equal(state.position(), [0.2, 0.0, 0.8])


def test_re_initialising_from_two_measurements_a_microsecond_apart_starts_at_rest():
    t = uniform_times(40)
    positions = np.tile([0.1, -0.3, 0.8], (40, 1))
    state, _ = run(CONFIG, t, positions)
    jumped = np.array([0.1, -0.1, 0.8])
    for _ in range(CONFIG.max_rejections):
        state, output = kalman_step(CONFIG, state, state.t + 1 / RATE_HZ, jumped)
        assert output.event == "outlier"
    # The next measurement 1 us after the last rejected one, 0.5 mm from it.
    state, output = kalman_step(CONFIG, state, state.t + 1e-6, jumped + [0.0005, 0.0, 0.0])
    assert output.event == "reinit"
    np.testing.assert_array_equal(state.velocity(), np.zeros(3))
    assert np.all(np.isfinite(state.P)) and np.all(np.linalg.eigvalsh(state.P) > 0)


def test_long_gap_resets_at_the_new_measurement():
    state, _ = run(CONFIG, uniform_times(30), np.tile([0.1, 0.0, 0.8], (30, 1)))
    z = np.array([0.4, 0.1, 0.9])
    t_late = state.t + CONFIG.max_gap_s + 0.01
    new, output = kalman_step(CONFIG, state, t_late, z)
    assert output.event == "reset" and new.n_resets == 1
    np.testing.assert_array_equal(new.position(), z)
    np.testing.assert_array_equal(new.velocity(), np.zeros(3))
    # A gap of missing samples shorter than max_gap_s is bridged by prediction instead.
    state, outputs = run(CONFIG, uniform_times(30), np.tile([0.1, 0.0, 0.8], (30, 1)))
    state, output = kalman_step(CONFIG, state, state.t + 0.8 * CONFIG.max_gap_s, [0.1, 0.0, 0.8])
    assert output.event == "update" and state.n_resets == 0


def test_reinitialises_after_too_many_rejections_of_a_genuine_jump():
    t = uniform_times(60)
    velocity = np.array([0.2, 0.0, 0.0])
    positions = np.array([0.1, -0.3, 0.8]) + velocity * (t - t[0])[:, None]
    # From sample 30 on, the marker is another one, 20 cm away, moving the same way.
    positions[30:] += [0.0, 0.2, 0.0]
    track = filter_track(CONFIG, t, positions)
    rejections = CONFIG.max_rejections
    assert track.events[30:30 + rejections] == ("outlier",) * rejections
    assert track.events[30 + rejections] == "reinit"
    assert set(track.events[31 + rejections:]) == {"update"}
    assert track.final_state.n_reinits == 1 and track.final_state.n_outliers == rejections
    # Two-point re-initialisation: the velocity is right at once.
    np.testing.assert_allclose(track.velocities[30 + rejections], velocity, atol=1e-6)
    np.testing.assert_allclose(track.positions[-1], positions[-1], atol=1e-4)


def test_missing_sample_is_a_prediction_and_p_grows():
    state, _ = run(CONFIG, uniform_times(20), np.tile([0.0, 0.0, 1.0], (20, 1)))
    for z in (None, [np.nan, 0.0, 1.0]):
        new, output = kalman_step(CONFIG, state, state.t + 1 / RATE_HZ, z)
        assert output.event == "predict" and output.innovation is None
        assert output.predicted_position is not None
        assert np.all(np.diag(new.P) > np.diag(state.P))
        assert new.n_missing == state.n_missing + 1 and new.t > state.t
        state = new


def test_missing_sample_before_initialisation_changes_nothing_but_the_count():
    state, output = kalman_step(CONFIG, kalman_initial_state(), 0.0, None)
    assert output.event == "predict" and not state.initialised and state.n_missing == 1
    assert math.isnan(state.t)
    state, output = kalman_step(CONFIG, state, -1.0, [0.0, 0.0, 0.0])
    assert output.event == "init" and state.initialised and state.t == -1.0


@st.composite
def messy_tracks(draw):
    """A random wrist track with gaps, outliers, duplicate and out-of-order timestamps."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n_steps = draw(st.integers(2, 150))
    dt = rng.uniform(0.2, 3.0, n_steps) / RATE_HZ
    t = 5.0 + np.cumsum(dt)
    # Slips of the clock: some samples repeat or go back in time.
    slips = rng.random(n_steps) < draw(st.floats(0.0, 0.2))
    t[slips] -= rng.uniform(0.0, 0.05, slips.sum())
    acceleration = rng.normal(0.0, 3.0, (n_steps, 3))
    positions = np.cumsum(np.cumsum(acceleration * dt[:, None], axis=0) * dt[:, None], axis=0)
    positions += rng.normal(0.0, draw(st.floats(1e-4, 3e-3)), positions.shape)
    outliers = rng.random(n_steps) < draw(st.floats(0.0, 0.2))
    positions[outliers] += rng.normal(0.0, 0.1, (outliers.sum(), 3))
    missing = rng.random(n_steps) < draw(st.floats(0.0, 0.4))
    positions[missing] = np.nan
    # Now and then a long pause.
    pauses = rng.random(n_steps) < 0.02
    t += np.cumsum(pauses * 1.0)
    return t, positions


config_strategy = st.builds(KalmanConfig, accel_sd=st.floats(0.05, 100.0),
                            measurement_sd=st.floats(1e-4, 1e-2),
                            max_rejections=st.integers(1, 8))


@given(messy_tracks(), config_strategy)
def test_p_stays_symmetric_positive_definite_and_the_state_finite(track, config):
    t, positions = track
    state = kalman_initial_state()
    counts = dict.fromkeys(EVENTS, 0)
    for t_k, z_k in zip(t, positions, strict=True):
        state, output = kalman_step(config, state, t_k, z_k)
        counts[output.event] += 1
        if state.initialised:
            assert np.all(np.isfinite(state.x)) and math.isfinite(state.t)
            np.testing.assert_array_equal(state.P, state.P.T)
            np.linalg.cholesky(state.P)
            assert state.rejections_in_row <= config.max_rejections
    assert state.n_duplicates == counts["duplicate"]
    assert state.n_outliers == counts["outlier"]
    assert state.n_resets == counts["reset"] and state.n_reinits == counts["reinit"]
    assert counts["init"] <= 1


@settings(max_examples=10)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.integers(0, 2**32 - 1))
def test_velocity_error_falls_with_more_data(velocity, seed):
    rng = np.random.default_rng(seed)
    config = KalmanConfig(accel_sd=0.1, measurement_sd=0.001)
    t = uniform_times(100)
    truth = np.asarray(velocity) * (t - t[0])[:, None]
    errors = []
    for _ in range(20):
        track = filter_track(config, t, truth + rng.normal(0.0, 0.001, truth.shape))
        errors.append(track.velocities[[9, 99]] - velocity)
    rmse = np.sqrt(np.mean(np.square(errors), axis=(0, 2)))
    assert rmse[1] < 0.5 * rmse[0]
    # The filter's own velocity uncertainty falls too.
    assert np.trace(track.covariances[99][3:6, 3:6]) < np.trace(track.covariances[9][3:6, 3:6])


def reach_tracks(rng, n_tracks, noise_sd):
    tracks, velocities = [], []
    for _ in range(n_tracks):
        t = uniform_times(240, rng.uniform(0, 100))
        start = rng.normal([0.2, -0.3, 0.78], 0.02)
        end = rng.normal([0.0, 0.0, 1.0], 0.03)
        clean, velocity = reach(t, start, end, t[0] + 0.5, rng.uniform(0.8, 1.2))
        tracks.append((t, clean + rng.normal(0.0, noise_sd, clean.shape)))
        velocities.append(velocity)
    return tracks, velocities


def test_fit_recovers_the_measurement_noise_and_a_sensible_process_noise(rng):
    tracks, velocities = reach_tracks(rng, 4, 0.0005)
    t, positions = tracks[0]
    positions = positions.copy()
    positions[50:60] = np.nan
    positions[120] += 0.08
    tracks[0] = (t, positions)
    config = fit_kalman_config(tracks, max_gap_s=0.3)
    assert config.measurement_sd == pytest.approx(0.0005, rel=0.2)
    assert 0.3 < config.accel_sd < 100.0 and config.max_gap_s == 0.3
    # The fitted filter beats a mis-scaled one on the same data.
    def error(cfg):
        return np.mean([np.sqrt(np.nanmean(np.square(filter_track(cfg, *tr).velocities - v)))
                        for tr, v in zip(tracks, velocities, strict=True)])
    assert error(config) < error(KalmanConfig(config.accel_sd * 30, config.measurement_sd))
    assert error(config) < error(KalmanConfig(config.accel_sd / 30, config.measurement_sd))


def test_measurement_sd_estimate_ignores_outliers_and_gaps(rng):
    t = uniform_times(600)
    positions = rng.normal(0.0, 0.002, (600, 3)) + np.sin(t)[:, None]
    positions[rng.random(600) < 0.02] += 0.1
    positions[100:130] = np.nan
    sd, n = estimate_measurement_sd(t, positions)
    assert sd == pytest.approx(0.002, rel=0.15) and 400 < n < 597
    sd, n = estimate_measurement_sd(t[:3], positions[:3])
    assert math.isnan(sd) and n == 0


def test_rts_smoother_beats_the_causal_filter(rng):
    (track,), (velocity,) = reach_tracks(rng, 1, 0.001)
    t, positions = track
    positions = positions.copy()
    positions[100:106] = np.nan
    positions[150] += [0.1, 0.0, 0.0]
    t = np.insert(t, 80, t[80])
    positions = np.insert(positions, 80, positions[80], axis=0)
    velocity = np.insert(velocity, 80, velocity[80], axis=0)
    config = KalmanConfig(accel_sd=3.0, measurement_sd=0.001)
    causal = filter_track(config, t, positions)
    smoothed_positions, smoothed = rts_smooth(config, t, positions)
    assert smoothed.shape == smoothed_positions.shape == (t.size, 3)
    assert np.all(np.isfinite(smoothed)) and causal.count("duplicate") == 1
    causal_rmse = np.sqrt(np.mean(np.square(causal.velocities - velocity)))
    smoothed_rmse = np.sqrt(np.mean(np.square(smoothed - velocity)))
    assert smoothed_rmse < 0.6 * causal_rmse
    np.testing.assert_array_equal(smoothed[81], smoothed[80])


def test_rts_smoother_handles_leading_missing_samples_and_resets():
    t = np.r_[uniform_times(20), uniform_times(20, 20.0)]
    positions = np.r_[np.tile([0.0, 0.0, 1.0], (20, 1)), np.tile([0.3, 0.0, 1.0], (20, 1))]
    positions[:3] = np.nan
    positions_s, velocities_s = rts_smooth(CONFIG, t, positions)
    assert np.all(np.isnan(positions_s[:3])) and np.all(np.isfinite(positions_s[3:]))
    # Each segment is smoothed on its own: no leakage across the reset.
    np.testing.assert_allclose(positions_s[3:20], positions[3:20], atol=1e-9)
    np.testing.assert_allclose(positions_s[20:], positions[20:], atol=1e-9)
    np.testing.assert_allclose(velocities_s[3:], 0.0, atol=1e-9)


@pytest.mark.parametrize(("field", "value", "match"), [
    ("accel_sd", 0.0, "accel_sd must be finite and in"),
    ("accel_sd", math.inf, "accel_sd must be finite and in"),
    ("measurement_sd", -1e-3, "measurement_sd must be finite and in"),
    ("measurement_sd", math.nan, "measurement_sd must be finite and in"),
    ("measurement_sd", 2.0, "measurement_sd must be finite and in"),
    ("gate_chi2", 0.0, "gate_chi2 must be finite and in"),
    ("max_gap_s", -0.1, "max_gap_s must be finite and in"),
    ("max_gap_s", "0.5", "max_gap_s must be a number, got '0.5'"),
    ("init_velocity_sd", 0.0, "init_velocity_sd must be finite and in"),
    ("init_accel_sd", math.inf, "init_accel_sd must be finite and in"),
    ("clock_back_tolerance_s", math.nan, "clock_back_tolerance_s must be finite and in"),
    ("max_rejections", 0, "max_rejections must be an integer >= 1"),
    ("max_rejections", 2.5, "max_rejections must be an integer >= 1"),
    ("max_rejections", 6.0, "max_rejections must be an integer >= 1"),
    ("max_rejections", True, "max_rejections must be an integer >= 1"),
    ("max_dropped_in_row", 0, "max_dropped_in_row must be an integer >= 1"),
])
def test_bad_config_is_refused(field, value, match):
    arguments = {"accel_sd": 1.0, "measurement_sd": 0.001, field: value}
    with pytest.raises(ValueError, match=match):
        KalmanConfig(**arguments)


def test_bad_step_arguments_are_refused():
    state = kalman_initial_state()
    with pytest.raises(ShapeError, match=r"z: expected shape \(3,\), got \(2,\)"):
        kalman_step(CONFIG, state, 0.0, [0.0, 0.0])
    with pytest.raises(ShapeError, match=r"z: expected shape \(3,\), got \(1, 3\)"):
        kalman_step(CONFIG, state, 0.0, [[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="z must be finite or NaN"):
        kalman_step(CONFIG, state, 0.0, [0.0, math.inf, 0.0])
    with pytest.raises(ValueError, match="t must be finite"):
        kalman_step(CONFIG, state, math.nan, [0.0, 0.0, 0.0])
    with pytest.raises(ShapeError, match=r"x: expected shape \(9,\)"):
        KalmanState(np.zeros(6), np.eye(9), 0.0, True)
    with pytest.raises(ShapeError, match=r"P_axis: expected shape \(3, 3\)"):
        KalmanState(np.zeros(9), np.eye(9), 0.0, True)
    with pytest.raises(ShapeError, match="z_rejected"):
        KalmanState(np.zeros(9), np.eye(3), 0.0, True, z_rejected=np.zeros(2))
    with pytest.raises(ValueError, match="unknown event"):
        KalmanOutput("jump")


@pytest.mark.parametrize("function", [filter_track, rts_smooth])
def test_bad_track_shapes_are_refused(function):
    t = uniform_times(5)
    with pytest.raises(ShapeError, match=r"positions: expected shape \(n_steps, 3\)"):
        function(CONFIG, t, np.zeros((5, 2)))
    with pytest.raises(ShapeError, match=r"positions: expected shape \(5, 3\), got \(4, 3\)"):
        function(CONFIG, t, np.zeros((4, 3)))
    with pytest.raises(ShapeError, match=r"t: expected shape \(n_steps,\)"):
        function(CONFIG, t[:, None], np.zeros((5, 3)))


def test_fit_refuses_bad_or_unusable_tracks():
    t = uniform_times(10)
    with pytest.raises(ShapeError, match="positions"):
        fit_kalman_config([(t, np.zeros(10))])
    with pytest.raises(DataError, match="no track has four consecutive"):
        fit_kalman_config([(t, np.full((10, 3), np.nan)), (t[:3], np.zeros((3, 3)))])
    with pytest.raises(DataError, match="no measurement noise"):
        fit_kalman_config([(t, np.zeros((10, 3)) + np.arange(10)[:, None])])
    noisy = np.random.default_rng(0).normal(0.0, 0.001, (10, 3))
    with pytest.raises(ValueError, match="gate_chi2 must be finite and in"):
        fit_kalman_config([(t, noisy)], gate_chi2=-1.0)

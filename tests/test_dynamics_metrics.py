import numpy as np
import pytest

from dynamics.errors import ShapeError
from dynamics.metrics import (
    dtw_distance,
    seds_error,
    swept_error_area,
    velocity_edot,
    velocity_rmse,
)


def test_rmse_is_mean_of_per_sample_rms():
    V = np.zeros((2, 2))
    F = np.array([[3.0, 4.0], [0.0, 2.0]])
    # Per-sample RMS over dimensions: sqrt(25/2) and sqrt(4/2).
    assert velocity_rmse(V, F) == pytest.approx((np.sqrt(12.5) + np.sqrt(2.0)) / 2)


def test_edot_by_angle_and_zero_velocities_left_out():
    V = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    F = np.array([[2.0, 0.0], [0.0, 5.0], [-1.0, 0.0], [1.0, 1.0]])
    assert velocity_edot(V, F) == pytest.approx((0.0 + 1.0 + 2.0) / 3)
    assert np.isnan(velocity_edot(np.zeros((2, 2)), np.ones((2, 2))))


def test_dtw_hand_computed():
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [2.0]])
    # Best path (0,0) (1,0) or (1,1), (2,1): costs 0 + 1 + 0.
    assert dtw_distance(a, b) == pytest.approx(1.0)
    assert dtw_distance(a, a) == 0.0
    c = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert dtw_distance(c, c[:1]) == pytest.approx(5.0)
    assert dtw_distance(a, b) == pytest.approx(dtw_distance(b, a))


def test_dtw_equals_a_plain_recursion(rng):
    a, b = rng.normal(size=(13, 2)), rng.normal(size=(7, 2))
    D = np.full((14, 8), np.inf)
    D[0, 0] = 0.0
    for i in range(13):
        for j in range(7):
            D[i + 1, j + 1] = np.linalg.norm(a[i] - b[j]) + min(D[i, j], D[i, j + 1], D[i + 1, j])
    assert dtw_distance(a, b) == pytest.approx(D[13, 7])


def test_swept_area_between_parallel_segments_is_the_rectangle():
    demo = np.stack([np.linspace(0, 10, 11), np.zeros(11)], axis=1)
    repro = np.stack([np.linspace(0, 10, 4), np.full(4, 2.0)], axis=1)
    assert swept_error_area(repro, demo) == pytest.approx(20.0)
    assert swept_error_area(demo, demo) == pytest.approx(0.0)


def test_swept_area_of_crossing_paths_uses_the_hull():
    demo = np.array([[0.0, 0.0], [1.0, 1.0]])
    repro = np.array([[0.0, 1.0], [1.0, 0.0]])
    assert swept_error_area(repro, demo) == pytest.approx(1.0)


def test_seds_error_components():
    V = np.array([[1.0, 0.0]])
    assert seds_error(V, V) == pytest.approx(0.0, abs=1e-9)
    # Opposite direction, same speed: r (1 - (-1))^2 + q * 4 = 0.6 * 4 + 0.4 * 4 = 4.
    assert seds_error(V, -V) == pytest.approx(2.0)
    # Same direction, double speed: q * 1.
    assert seds_error(V, 2 * V) == pytest.approx(np.sqrt(0.4))


def test_shape_errors():
    with pytest.raises(ShapeError, match="V_pred"):
        velocity_rmse(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ShapeError, match="demonstration"):
        swept_error_area(np.zeros((3, 2)), np.zeros((3, 3)))

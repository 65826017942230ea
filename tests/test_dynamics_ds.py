import numpy as np
import pytest

from dynamics.ds import rollout, velocity_grid


def test_euler_rollout_of_a_linear_system_matches_closed_form():
    run = rollout(lambda x: -2.0 * x, [[1.0, 0.0]], np.zeros(2), dt=0.1, tol=1e-3,
                  max_steps=1000)
    traj = run.trajectories[0]
    n = np.arange(traj.shape[0])
    np.testing.assert_allclose(traj[:, 0], 0.8 ** n)
    # First n with 0.8^n <= 1e-3 is 31.
    assert traj.shape[0] == 32 and run.converged[0]
    assert run.durations[0] == pytest.approx(3.1)


def test_rk4_is_more_accurate_than_euler():
    f = lambda x: -x  # noqa: E731
    exact = np.exp(-1.0)
    euler = rollout(f, [1.0], [0.0], 0.1, 1e-12, 10).trajectories[0][-1, 0]
    rk4 = rollout(f, [1.0], [0.0], 0.1, 1e-12, 10, method="rk4").trajectories[0][-1, 0]
    assert abs(rk4 - exact) < 1e-6 < abs(euler - exact)


def test_batched_rollout_equals_individual_rollouts(rng):
    A = np.array([[-1.0, 3.0], [-3.0, -1.0]])
    f = lambda x: x @ A.T  # noqa: E731
    starts = rng.normal(0, 5, (4, 2))
    batch = rollout(f, starts, np.zeros(2), 0.01, 1e-2, 2000)
    for start, traj in zip(starts, batch.trajectories, strict=True):
        single = rollout(f, start, np.zeros(2), 0.01, 1e-2, 2000).trajectories[0]
        np.testing.assert_allclose(traj, single)
    assert batch.converged.all()


def test_step_limit_reports_non_convergence():
    run = rollout(lambda x: np.zeros_like(x), [[1.0, 1.0]], np.zeros(2), 0.1, 0.1, 5)
    assert not run.converged[0] and run.trajectories[0].shape == (6, 2)
    assert run.final_distance[0] == pytest.approx(np.sqrt(2))


def test_velocity_grid_layout():
    axes, V = velocity_grid(lambda x: np.stack([x[:, 0], 2 * x[:, 1]], axis=1), [0, 0],
                            [1, 2], 3)
    assert V.shape == (3, 3, 2)
    np.testing.assert_allclose(axes[1], [0, 1, 2])
    np.testing.assert_allclose(V[2, 1], [1.0, 2.0])

import numpy as np
import pytest
from _support import random_spd
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import approx_fprime

from dynamics import seds as seds_module
from dynamics.errors import NotFittedError, ShapeError, StabilityError
from dynamics.gmr import gmr_conditioner, gmr_mean
from dynamics.seds import (
    SEDS,
    SEDSParams,
    preprocess_demonstrations,
    seds_fit,
    seds_initial_rows,
    seds_velocity,
    seds_velocity_one,
    stable_matrix,
)


def _params_from_free(rng, n_components, n_dims, margin, scale=1.0):
    B = rng.normal(0, scale, (n_components, n_dims, n_dims))
    C = rng.normal(0, 3 * scale, (n_components, n_dims, n_dims))
    priors = rng.uniform(0.1, 1, n_components)
    return SEDSParams(
        priors=priors / priors.sum(), means=rng.normal(0, 2, (n_components, n_dims)),
        covariances=np.stack([random_spd(rng, n_dims, 0.3) for _ in range(n_components)]),
        A=stable_matrix(B, C, margin),
        velocity_covariances=np.stack([np.eye(n_dims)] * n_components),
        attractor=rng.normal(0, 1, n_dims))


@given(seed=st.integers(0, 2**32 - 1), n_components=st.integers(1, 8),
       n_dims=st.integers(1, 4), margin=st.floats(1e-6, 1.0))
def test_any_free_parameters_give_a_lyapunov_decreasing_field(seed, n_components, n_dims,
                                                              margin):
    rng = np.random.default_rng(seed)
    params = _params_from_free(rng, n_components, n_dims, margin, scale=rng.uniform(0.01, 10))
    assert params.max_sym_eigenvalue <= -margin * (1 - 1e-9)
    x = params.attractor + rng.normal(0, 1, (200, n_dims)) * 10.0 ** rng.uniform(-4, 3, (200, 1))
    offset = x - params.attractor
    dV = np.einsum("nd,nd->n", offset, seds_velocity(params, x))
    assert np.all(dV < 0.0)
    # The decrease is at least margin/2 ||x - x*||^2 (A + A^T <= -margin I).
    assert np.all(dV <= -0.5 * margin * (offset ** 2).sum(axis=1) * (1 - 1e-9))


def test_unstable_parameters_are_refused(rng):
    params = _params_from_free(rng, 2, 2, 0.1)
    fields = {name: getattr(params, name) for name in
              ("priors", "means", "covariances", "velocity_covariances", "attractor")}
    A = np.array(params.A)
    A[1] = np.array([[0.1, 0.0], [0.0, -1.0]])
    with pytest.raises(StabilityError, match="largest eigenvalue of A_k \\+ A_k\\^T is 0.2"):
        SEDSParams(A=A, **fields)
    with pytest.raises(ShapeError, match="A: expected shape"):
        SEDSParams(A=A[:1], **fields)


def test_joint_gmm_readout_equals_the_field(rng):
    params = _params_from_free(rng, 4, 3, 0.05)
    x = rng.normal(0, 2, (50, 3))
    cond = gmr_conditioner(params.joint_gmm(), [0, 1, 2], [3, 4, 5])
    np.testing.assert_allclose(gmr_mean(cond, x - params.attractor), seds_velocity(params, x),
                               rtol=1e-9, atol=1e-12)
    for row in x[:5]:
        np.testing.assert_allclose(seds_velocity_one(params, row),
                                   seds_velocity(params, row[None])[0], rtol=1e-12)


def _spiral_demos(rng, n_demos=4, n_steps=800, dt=0.01):
    """Demonstrations of a known stable linear spiral xdot = A x with A + A^T < 0."""
    A = np.array([[-1.0, -2.0], [2.0, -1.0]])
    demos = []
    for angle in np.linspace(0.3, 2.0, n_demos):
        x = np.empty((n_steps, 2))
        x[0] = 3.0 * np.array([np.cos(angle), np.sin(angle)])
        for i in range(1, n_steps):
            x[i] = x[i - 1] + dt * A @ x[i - 1]
        demos.append(x + np.array([0.5, -0.2]) + 1e-4 * rng.standard_normal(x.shape))
    return A, demos, dt


@pytest.mark.parametrize("objective", ["mse", "likelihood"])
def test_fit_recovers_a_known_stable_system(rng, objective):
    A, demos, dt = _spiral_demos(rng)
    data = preprocess_demonstrations(demos, dt)
    params, info = seds_fit(data.X, data.Xdot, 2, np.random.default_rng(0),
                            attractor=data.attractor, objective=objective)
    np.testing.assert_allclose(params.attractor, [0.5, -0.2], atol=0.01)
    probe = params.attractor + rng.uniform(-2, 2, (100, 2))
    truth = (probe - params.attractor) @ A.T
    error = np.linalg.norm(seds_velocity(params, probe) - truth, axis=1)
    assert np.median(error / np.linalg.norm(truth, axis=1)) < 0.1
    assert params.max_sym_eigenvalue < 0


def test_fit_is_deterministic_for_a_seed(rng):
    _, demos, dt = _spiral_demos(rng)
    data = preprocess_demonstrations(demos, dt)
    a = SEDS(n_components=3, random_state=4, max_iter=50).fit(data.X, data.Xdot, data.attractor)
    b = SEDS(n_components=3, random_state=4, max_iter=50).fit(data.X, data.Xdot, data.attractor)
    np.testing.assert_array_equal(a.params_.A, b.params_.A)
    np.testing.assert_array_equal(a.predict(data.X[:10]), b.predict(data.X[:10]))


def test_estimator_needs_fit():
    with pytest.raises(NotFittedError, match="SEDS is not fitted"):
        SEDS().predict(np.zeros((1, 2)))


@pytest.mark.parametrize("objective", ["mse", "likelihood"])
@pytest.mark.parametrize("n_dims", [2, 3])
def test_objective_gradient_matches_finite_differences(rng, objective, n_dims):
    X = rng.normal(size=(60, n_dims))
    V = -X + 0.3 * rng.normal(size=X.shape)
    V[5] = 0.0
    layout = seds_module._Layout(3, n_dims, objective == "likelihood")
    rows = rng.choice(X.shape[0], 3, replace=False)
    theta = seds_module._initial_theta(layout, X, V, 3, rows, 0.01, 1e-4, 1e-6)
    theta = theta + 0.1 * rng.normal(size=layout.size)
    args = (layout, X, V, objective, 0.01, 1e-4, 2.0, 0.5 if objective == "mse" else 0.0)
    value, grad = seds_module._objective(theta, *args)
    numeric = approx_fprime(theta, lambda t: seds_module._objective(t, *args)[0], 1e-7)
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-5 * max(1.0, abs(value)))


def test_preprocessing_drops_still_samples_and_shifts_to_the_mean_end():
    t = np.arange(6) * 0.5
    demo_a = np.array([[0, 0], [0, 0], [1, 0], [2, 0], [3, 0], [3, 0]], dtype=float)
    demo_b = demo_a + np.array([0.0, 1.0])
    data = preprocess_demonstrations([demo_a, [*demo_b]], [t, t], still_speed=0.1)
    np.testing.assert_allclose(data.attractor, [3.0, 0.5])
    # Kept: the last still sample before motion, the moving ones, and the arrival.
    assert data.X.shape == (8, 2)
    np.testing.assert_array_equal(data.starts, [0, 4])
    np.testing.assert_allclose(data.X[:4], [[0, 0.5], [1, 0.5], [2, 0.5], [3, 0.5]])
    np.testing.assert_allclose(data.Xdot[:4], [[2, 0], [2, 0], [2, 0], [0, 0]])
    with pytest.raises(ValueError, match=r"times\[0\]: timestamps must be strictly increasing"):
        preprocess_demonstrations([demo_a], [np.zeros(6)])


def test_a_fit_from_drawn_rows_is_the_fit_from_the_generator(rng):
    X = rng.normal(0.0, 1.0, (120, 2))
    V = -X @ np.array([[1.0, 0.5], [-0.5, 1.0]]).T + 0.05 * rng.normal(size=X.shape)
    direct, _ = seds_fit(X, V, 3, np.random.default_rng(3), objective="likelihood",
                         max_iter=40)
    generator = np.random.default_rng(3)
    rows = seds_initial_rows(X, V, 3, generator)
    drawn, _ = seds_fit(X, V, 3, None, objective="likelihood", max_iter=40, init_rows=rows)
    for name in ("priors", "means", "covariances", "A", "velocity_covariances"):
        np.testing.assert_array_equal(getattr(drawn, name), getattr(direct, name))
    with pytest.raises(ValueError, match="init_rows must be 3 row indices"):
        seds_fit(X, V, 3, None, init_rows=[0, 1, 500])

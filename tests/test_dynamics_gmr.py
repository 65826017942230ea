import numpy as np
import pytest
from _support import random_gmm, random_spd
from hypothesis import given
from hypothesis import strategies as st

from dynamics.errors import ShapeError
from dynamics.gmm import GMMParams, gmm_log_density
from dynamics.gmr import (
    gmr_conditioner,
    gmr_log_density,
    gmr_log_density_one,
    gmr_log_weights,
    gmr_mean,
    gmr_mean_one,
    gmr_predict,
    gmr_predict_one,
)


def _marginal(params, idx):
    idx = np.asarray(idx)
    return GMMParams(params.priors, params.means[:, idx],
                     params.covariances[:, idx[:, None], idx[None, :]])


@given(seed=st.integers(0, 2**32 - 1), n_in=st.integers(1, 3), n_out=st.integers(1, 3))
def test_single_component_equals_closed_form_gaussian_conditioning(seed, n_in, n_out):
    rng = np.random.default_rng(seed)
    n = n_in + n_out
    mu, S = rng.normal(size=n), random_spd(rng, n)
    perm = rng.permutation(n)
    in_idx, out_idx = perm[:n_in], perm[n_in:]
    cond = gmr_conditioner(GMMParams(np.ones(1), mu[None], S[None]), in_idx, out_idx)
    x = rng.normal(size=n_in)
    S_oi = S[np.ix_(out_idx, in_idx)]
    S_ii = S[np.ix_(in_idx, in_idx)]
    expected_mean = mu[out_idx] + S_oi @ np.linalg.solve(S_ii, x - mu[in_idx])
    expected_cov = S[np.ix_(out_idx, out_idx)] - S_oi @ np.linalg.solve(S_ii, S_oi.T)
    mean, cov = gmr_predict(cond, x[None])
    np.testing.assert_allclose(mean[0], expected_mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(cov[0], expected_cov, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("n_in,n_out", [(1, 1), (2, 1), (1, 2), (2, 2), (3, 3)])
def test_conditional_density_is_joint_over_marginal(rng, n_in, n_out):
    params = random_gmm(rng, 4, n_in + n_out)
    in_idx, out_idx = list(range(n_in)), list(range(n_in, n_in + n_out))
    cond = gmr_conditioner(params, in_idx, out_idx)
    Z = rng.normal(0, 2, (40, n_in + n_out))
    expected = gmm_log_density(params, Z) - gmm_log_density(_marginal(params, in_idx),
                                                            Z[:, in_idx])
    np.testing.assert_allclose(gmr_log_density(cond, Z[:, in_idx], Z[:, out_idx]), expected,
                               rtol=1e-9, atol=1e-9)


def test_mixture_moments_match_quadrature_in_one_output_dimension(rng):
    params = random_gmm(rng, 5, 2)
    cond = gmr_conditioner(params, [0], [1])
    grid = np.linspace(-25, 25, 40001)
    for x in rng.normal(0, 2, 4):
        density = np.exp(gmr_log_density(cond, np.full((grid.size, 1), x), grid[:, None]))
        step = grid[1] - grid[0]
        mass = density.sum() * step
        mean = (grid * density).sum() * step
        var = ((grid - mean) ** 2 * density).sum() * step
        m, c = gmr_predict(cond, [[x]])
        assert mass == pytest.approx(1.0, abs=1e-6)
        assert m[0, 0] == pytest.approx(mean, abs=1e-6)
        assert c[0, 0, 0] == pytest.approx(var, rel=1e-5)


@pytest.mark.parametrize("n_out", [1, 2, 3])
def test_predicted_covariance_has_the_stated_coverage(rng, n_out):
    """Monte Carlo: samples of p(x_out | x_in) fall in the 90% ellipsoid of the K=1 readout."""
    from scipy.stats import chi2

    n = 2 + n_out
    mu, S = rng.normal(size=n), random_spd(rng, n)
    cond = gmr_conditioner(GMMParams(np.ones(1), mu[None], S[None]), [0, 1],
                           list(range(2, n)))
    X = rng.multivariate_normal(mu, S, size=20000)
    mean, cov = gmr_predict(cond, X[:, :2])
    resid = X[:, 2:] - mean
    maha = np.einsum("ni,nij,nj->n", resid, np.linalg.inv(cov), resid)
    coverage = np.mean(maha <= chi2.ppf(0.9, n_out))
    assert coverage == pytest.approx(0.9, abs=0.01)


def test_fast_paths_equal_batched(rng):
    params = random_gmm(rng, 6, 4)
    cond = gmr_conditioner(params, [3, 0], [1, 2])
    X_in, X_out = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    mean, cov = gmr_predict(cond, X_in)
    np.testing.assert_allclose(gmr_mean(cond, X_in), mean, rtol=1e-12)
    log_density = gmr_log_density(cond, X_in, X_out)
    for i in range(20):
        np.testing.assert_allclose(gmr_mean_one(cond, X_in[i]), mean[i], rtol=1e-10)
        m, c = gmr_predict_one(cond, X_in[i])
        np.testing.assert_allclose(c, cov[i], rtol=1e-10, atol=1e-12)
        assert gmr_log_density_one(cond, X_in[i], X_out[i]) == pytest.approx(log_density[i])
    np.testing.assert_allclose(np.exp(gmr_log_weights(cond, X_in)).sum(axis=1), 1.0)


def test_far_queries_stay_finite(rng):
    params = random_gmm(rng, 3, 2)
    cond = gmr_conditioner(params, [0], [1])
    mean = gmr_mean(cond, [[1e4], [-1e4]])
    assert np.all(np.isfinite(mean))


def test_agrees_with_the_gmr_package(rng):
    gmr = pytest.importorskip("gmr")
    params = random_gmm(rng, 7, 4)
    peer = gmr.GMM(7, priors=np.array(params.priors), means=np.array(params.means),
                   covariances=np.array(params.covariances))
    X = rng.normal(0, 3, (500, 2))
    np.testing.assert_allclose(gmr_mean(gmr_conditioner(params, [0, 1], [2, 3]), X),
                               peer.predict(np.array([0, 1]), X), rtol=1e-9, atol=1e-9)


def test_argument_errors(rng):
    params = random_gmm(rng, 2, 3)
    with pytest.raises(ValueError, match="overlap"):
        gmr_conditioner(params, [0, 1], [1, 2])
    with pytest.raises(ValueError, match=r"in_idx: expected unique indices in \[0, 3\)"):
        gmr_conditioner(params, [3], [0])
    cond = gmr_conditioner(params, [0], [1, 2])
    with pytest.raises(ShapeError, match=r"X_in: expected shape \(n_samples, 1\), got \(4,\)"):
        gmr_mean(cond, np.zeros(4))
    with pytest.raises(ShapeError, match=r"x_in: expected shape \(1,\)"):
        gmr_mean_one(cond, np.zeros(2))
    with pytest.raises(ShapeError, match="X_out"):
        gmr_log_density(cond, np.zeros((3, 1)), np.zeros((2, 2)))


def test_batched_log_density_survives_weights_that_underflow():
    """A component whose input weight is below e^-745 still carries its output likelihood."""
    params = GMMParams(np.array([0.5, 0.5]), np.array([[0.0, 0.0], [-10.0, 50.0]]),
                       np.stack([np.diag([0.01, 1.0]), np.diag([1.0, 1.0])]))
    cond = gmr_conditioner(params, [0], [1])
    x_in, x_out = np.array([[-3.0]]), np.array([[0.5]])
    expected = gmr_log_density_one(cond, x_in[0], x_out[0])
    assert gmr_log_density(cond, x_in, x_out)[0] == pytest.approx(expected, rel=1e-12)
    assert np.all(np.isfinite(gmr_log_weights(cond, x_in)))

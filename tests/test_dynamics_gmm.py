import numpy as np
import pytest
from _support import random_gmm
from scipy.stats import multivariate_normal

from dynamics.errors import ConvergenceError, NotFittedError, ShapeError
from dynamics.gmm import (
    GaussianMixture,
    GMMParams,
    fit_gmm,
    gmm_bic,
    gmm_log_density,
    gmm_log_responsibilities,
    kmeans_plusplus,
    select_n_components_bic,
)


def _sample(rng, params, n):
    labels = rng.choice(params.n_components, size=n, p=params.priors)
    return np.stack([rng.multivariate_normal(params.means[k], params.covariances[k])
                     for k in labels])


@pytest.mark.parametrize("n_dims", [1, 2, 3])
def test_log_density_equals_scipy(rng, n_dims):
    params = random_gmm(rng, 3, n_dims, spread=3.0)
    X = rng.normal(0, 4, (50, n_dims))
    expected = np.log(sum(w * multivariate_normal(m, c).pdf(X).reshape(-1) for w, m, c in
                          zip(params.priors, params.means, params.covariances, strict=True)))
    np.testing.assert_allclose(gmm_log_density(params, X), expected, rtol=1e-10)


def test_responsibilities_are_normalised_posteriors(rng):
    params = random_gmm(rng, 4, 2, spread=3.0)
    X = rng.normal(0, 3, (30, 2))
    log_resp = gmm_log_responsibilities(params, X)
    np.testing.assert_allclose(np.exp(log_resp).sum(axis=1), 1.0, atol=1e-12)
    k = 2
    joint = params.priors[k] * multivariate_normal(params.means[k], params.covariances[k]).pdf(X)
    np.testing.assert_allclose(np.exp(log_resp[:, k]),
                               joint / np.exp(gmm_log_density(params, X)), rtol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_em_never_decreases_the_log_likelihood(seed):
    rng = np.random.default_rng(seed)
    truth = random_gmm(rng, 3, 2, spread=3.0)
    X = _sample(rng, truth, 400)
    _, history = fit_gmm(X, 4, rng, reg_covar=1e-9, tol=0.0, max_iter=60)
    assert len(history) == 61
    assert np.all(np.diff(history) >= -1e-9 * np.abs(history[:-1]))


def test_em_recovers_well_separated_components(rng):
    truth = GMMParams(np.array([0.3, 0.7]), np.array([[-5.0, 0.0], [5.0, 1.0]]),
                      np.stack([np.eye(2), np.diag([2.0, 0.5])]))
    X = _sample(rng, truth, 4000)
    params, _ = fit_gmm(X, 2, rng)
    order = np.argsort(params.means[:, 0])
    np.testing.assert_allclose(params.priors[order], truth.priors, atol=0.03)
    np.testing.assert_allclose(params.means[order], truth.means, atol=0.1)
    np.testing.assert_allclose(params.covariances[order], truth.covariances, atol=0.15)


def test_fit_is_deterministic_for_a_seed(rng):
    X = rng.normal(size=(200, 2))
    a, _ = fit_gmm(X, 3, np.random.default_rng(7))
    b, _ = fit_gmm(X, 3, np.random.default_rng(7))
    np.testing.assert_array_equal(a.means, b.means)


def test_bic_selects_the_true_number_of_components(rng):
    truth = GMMParams(np.full(3, 1 / 3), np.array([[-6.0, 0.0], [0.0, 6.0], [6.0, 0.0]]),
                      np.stack([np.eye(2)] * 3))
    X = _sample(rng, truth, 900)
    best_k, params, _, bics = select_n_components_bic(X, range(1, 7), rng)
    assert best_k == 3
    assert bics[3] == pytest.approx(gmm_bic(params, X))


def test_bic_draws_every_start_first_as_fitting_one_after_another_would(rng):
    X = np.vstack([rng.normal(-3.0, 1.0, (150, 2)), rng.normal(3.0, 1.0, (150, 2))])
    # The reference: each candidate fitted in turn from one generator, which its k-means++
    # seeding advances.
    reference = np.random.default_rng(5)
    expected = {k: gmm_bic(fit_gmm(X, k, reference, n_init=2)[0], X) for k in (1, 2, 3, 4)}
    after_reference = reference.random()

    def backwards(fn, items):
        # A parallel map may run the fits in any order; only the results' order counts.
        items = list(items)
        return reversed([fn(item) for item in reversed(items)])

    generator = np.random.default_rng(5)
    best_k, _, _, bics = select_n_components_bic(X, (1, 2, 3, 4), generator, n_init=2,
                                                 map_fn=backwards)
    assert bics == pytest.approx(expected, rel=1e-12) and best_k == 2
    # ... and leaves the generator where the sequential fits left it.
    assert generator.random() == after_reference


def test_kmeans_plusplus_picks_data_points(rng):
    X = rng.normal(size=(100, 3))
    centers = kmeans_plusplus(X, 5, rng)
    assert all(np.any(np.all(X == c, axis=1)) for c in centers)


def test_params_validation():
    good = dict(priors=[0.5, 0.5], means=np.zeros((2, 2)), covariances=np.stack([np.eye(2)] * 2))
    with pytest.raises(ValueError, match="sum to 1"):
        GMMParams(**{**good, "priors": [0.5, 0.6]})
    with pytest.raises(ShapeError, match="means: expected shape"):
        GMMParams(**{**good, "means": np.zeros((3, 2))})
    with pytest.raises(ValueError, match=r"covariances\[1\] is not positive definite"):
        GMMParams(**{**good, "covariances": np.stack([np.eye(2), -np.eye(2)])})
    with pytest.raises(ValueError, match="symmetric"):
        GMMParams(**{**good, "covariances": np.stack([np.eye(2), [[1.0, 0.5], [0.0, 1.0]]])})
    params = GMMParams(**good)
    with pytest.raises(ValueError, match="read-only"):
        params.means[0, 0] = 1.0


def test_estimator_conventions(rng):
    model = GaussianMixture(n_components="bic", bic_candidates=range(1, 4), random_state=0)
    with pytest.raises(NotFittedError, match="not fitted"):
        model.score_samples(np.zeros((1, 2)))
    X = rng.normal(size=(300, 2))
    assert model.fit(X) is model
    assert model.predict_proba(X).shape == (300, model.params_.n_components)
    with pytest.raises(ConvergenceError, match="cannot fit 5 components to 3 samples"):
        fit_gmm(X[:3], 5, rng)
    with pytest.raises(ShapeError, match=r"X: expected shape \(n_samples, 2\)"):
        model.score_samples(np.zeros(2))


def test_history_ends_with_the_returned_params(rng):
    X = rng.normal(size=(300, 2))
    for max_iter in (0, 1, 5):
        params, history = fit_gmm(X, 3, np.random.default_rng(1), max_iter=max_iter, tol=0.0)
        assert len(history) == max_iter + 1
        assert history[-1] == pytest.approx(gmm_log_density(params, X).mean(), rel=1e-12)
    with pytest.raises(ValueError, match="init_means must have 3 rows"):
        fit_gmm(X, 3, rng, init_means=X[:2])


def test_fit_refuses_non_finite_samples_naming_the_row(rng):
    X = rng.normal(size=(50, 2))
    X[17, 1] = np.nan
    with pytest.raises(ValueError, match=r"X must be finite: row 17 of 50 is \[.*nan\]"):
        fit_gmm(X, 2, rng)

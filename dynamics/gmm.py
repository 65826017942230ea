"""Gaussian mixture models: frozen parameters, log-densities, EM with k-means++ start, BIC.

A mixture of ``K`` Gaussians in ``D`` dimensions,

    p(x) = sum_k pi_k N(x | mu_k, Sigma_k),

is held by :class:`GMMParams` (``priors (K,)``, ``means (K, D)``, ``covariances (K, D, D)``).
Every density is computed in log space through Cholesky factors; responsibilities are normalised
with ``logsumexp``. Regularisation is explicit: EM adds ``reg_covar * I`` to every covariance
estimate (the scikit-learn convention) and says so in its docstring.

References
----------
C. M. Bishop, *Pattern Recognition and Machine Learning*, 2006, sections 9.2 (EM) and 4.4.1 (BIC).
D. Arthur and S. Vassilvitskii, "k-means++: the advantages of careful seeding", SODA 2007.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.special import logsumexp

from ._checks import as_matrix, readonly
from .errors import ConvergenceError, NotFittedError, ShapeError

__all__ = [
    "GMMParams",
    "GaussianMixture",
    "fit_gmm",
    "gaussian_log_pdf",
    "gmm_log_joint",
    "gmm_log_density",
    "gmm_log_responsibilities",
    "gmm_n_parameters",
    "gmm_bic",
    "select_n_components_bic",
    "kmeans_plusplus",
    "kmeans_plusplus_rows",
    "cholesky_stack",
]

_LOG_2PI = np.log(2.0 * np.pi)
#: Relative tolerance on priors summing to one and on covariance symmetry.
_PARAM_RTOL = 1e-8


def cholesky_stack(covariances: np.ndarray, name: str = "covariances") -> np.ndarray:
    """Lower Cholesky factors of a stack of SPD matrices, ``(K, D, D) -> (K, D, D)``.

    Raises
    ------
    ValueError
        Naming the first component that is not positive definite.
    """
    try:
        return np.linalg.cholesky(covariances)
    except np.linalg.LinAlgError:
        for k, cov in enumerate(covariances):
            try:
                np.linalg.cholesky(cov)
            except np.linalg.LinAlgError:
                raise ValueError(f"{name}[{k}] is not positive definite") from None
        raise


@dataclass(frozen=True, eq=False)
class GMMParams:
    """Parameters of a Gaussian mixture; validated once, arrays read-only float64.

    Attributes
    ----------
    priors : ndarray, shape (K,)
        Mixing weights, positive, summing to one.
    means : ndarray, shape (K, D)
        Component means.
    covariances : ndarray, shape (K, D, D)
        Symmetric positive-definite component covariances.
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    def __post_init__(self):
        priors = np.asarray(self.priors, dtype=np.float64)
        means = np.asarray(self.means, dtype=np.float64)
        covariances = np.asarray(self.covariances, dtype=np.float64)
        if priors.ndim != 1 or priors.size == 0:
            raise ShapeError("priors", "(K,)", priors.shape)
        n_components = priors.shape[0]
        if means.ndim != 2 or means.shape[0] != n_components:
            raise ShapeError("means", f"({n_components}, D)", means.shape)
        n_dims = means.shape[1]
        if covariances.shape != (n_components, n_dims, n_dims):
            raise ShapeError("covariances", f"({n_components}, {n_dims}, {n_dims})",
                             covariances.shape)
        if not (np.all(np.isfinite(priors)) and np.all(np.isfinite(means))
                and np.all(np.isfinite(covariances))):
            raise ValueError("GMM parameters must be finite")
        if np.any(priors <= 0.0) or abs(priors.sum() - 1.0) > _PARAM_RTOL * n_components:
            raise ValueError(f"priors must be positive and sum to 1, got sum {priors.sum():.12g}")
        asym = np.abs(covariances - covariances.transpose(0, 2, 1)).max()
        if asym > _PARAM_RTOL * max(1.0, np.abs(covariances).max()):
            raise ValueError(f"covariances must be symmetric (max asymmetry {asym:.3g})")
        cholesky_stack(covariances)
        object.__setattr__(self, "priors", readonly(priors))
        object.__setattr__(self, "means", readonly(means))
        object.__setattr__(self, "covariances", readonly(covariances))

    @property
    def n_components(self) -> int:
        """Number of components ``K``."""
        return self.priors.shape[0]

    @property
    def n_dims(self) -> int:
        """Dimension ``D`` of the modelled space."""
        return self.means.shape[1]


def gaussian_log_pdf(X: np.ndarray, means: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """Log-density of every sample under every Gaussian, from Cholesky factors.

    Parameters
    ----------
    X : ndarray, shape (n_samples, D)
    means : ndarray, shape (K, D)
    chol : ndarray, shape (K, D, D)
        Lower Cholesky factors ``L_k`` with ``Sigma_k = L_k L_k^T``.

    Returns
    -------
    ndarray, shape (n_samples, K)
        ``log N(x_n | mu_k, Sigma_k) = -1/2 (D log 2 pi + ||L_k^{-1}(x_n - mu_k)||^2) - sum log
        diag(L_k)``.
    """
    return _log_pdf_by_component(np.ascontiguousarray(X.T), means, chol).T


def _log_pdf_by_component(XT: np.ndarray, means: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """:func:`gaussian_log_pdf` of samples ``XT (D, n_samples)`` as ``(K, n_samples)``.

    Component-major with samples last: one batched product per component over contiguous rows,
    and the sum over the D coordinates adds whole rows.
    """
    n_dims = means.shape[1]
    # z = L_k^{-1} (x - mu_k) = L_k^{-1} x - L_k^{-1} mu_k: one inverse of a small triangular
    # factor per component, then a single batched product over all samples.
    chol_inv = np.linalg.inv(chol)
    z = chol_inv @ XT - chol_inv @ means[:, :, None]
    maha = (z * z).sum(axis=1)
    log_det = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return -0.5 * (n_dims * _LOG_2PI + maha) - log_det[:, None]


def _log_joint_by_component(params: GMMParams, XT: np.ndarray) -> np.ndarray:
    """``log pi_k + log N(x_n | mu_k, Sigma_k)`` of samples ``XT (D, n)``, shape ``(K, n)``."""
    chol = np.linalg.cholesky(params.covariances)
    return _log_pdf_by_component(XT, params.means, chol) + np.log(params.priors)[:, None]


def gmm_log_joint(params: GMMParams, X) -> np.ndarray:
    """``log pi_k + log N(x_n | mu_k, Sigma_k)``, shape ``(n_samples, K)``."""
    X = as_matrix("X", X, params.n_dims)
    return _log_joint_by_component(params, np.ascontiguousarray(X.T)).T


def gmm_log_density(params: GMMParams, X) -> np.ndarray:
    """Log-density ``log p(x_n)`` of each sample, shape ``(n_samples,)``."""
    return logsumexp(gmm_log_joint(params, X), axis=1)


def gmm_log_responsibilities(params: GMMParams, X) -> np.ndarray:
    """Log posterior ``log p(k | x_n)``, shape ``(n_samples, K)``; rows logsumexp to zero."""
    log_joint = gmm_log_joint(params, X)
    return log_joint - logsumexp(log_joint, axis=1, keepdims=True)


def kmeans_plusplus(X: np.ndarray, n_clusters: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding: ``n_clusters`` rows of ``X`` drawn with D^2 weighting, ``(K, D)``."""
    return X[kmeans_plusplus_rows(X, n_clusters, rng)]


def kmeans_plusplus_rows(X: np.ndarray, n_clusters: int, rng: np.random.Generator
                         ) -> np.ndarray:
    """The rows ``(K,)`` of ``X`` that :func:`kmeans_plusplus` draws (D^2 weighting)."""
    n_samples = X.shape[0]
    rows = np.empty(n_clusters, dtype=np.intp)
    rows[0] = rng.integers(n_samples)
    closest_sq = ((X - X[rows[0]]) ** 2).sum(axis=1)
    for k in range(1, n_clusters):
        total = closest_sq.sum()
        if total <= 0.0:
            # Fewer distinct points than clusters: the remaining centres duplicate existing ones.
            rows[k:] = rows[0]
            break
        rows[k] = rng.choice(n_samples, p=closest_sq / total)
        closest_sq = np.minimum(closest_sq, ((X - X[rows[k]]) ** 2).sum(axis=1))
    return rows


def _m_step(XT: np.ndarray, resp: np.ndarray, reg_covar: float) -> GMMParams:
    """Maximisation step for samples ``XT (D, n)`` from responsibilities ``(K, n)``; adds
    ``reg_covar * I``."""
    n_k = resp.sum(axis=1) + 10.0 * np.finfo(float).eps
    means = (resp @ XT.T) / n_k[:, None]
    diff = XT[None, :, :] - means[:, :, None]
    covariances = ((resp[:, None, :] * diff) @ diff.transpose(0, 2, 1)) / n_k[:, None, None]
    covariances = 0.5 * (covariances + covariances.transpose(0, 2, 1))
    covariances += reg_covar * np.eye(XT.shape[0])[None, :, :]
    return GMMParams(n_k / n_k.sum(), means, covariances)


def _hard_assignment(XT: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """One-hot responsibilities ``(K, n)`` of each sample's nearest centre."""
    labels = ((XT[None, :, :] - centers[:, :, None]) ** 2).sum(axis=1).argmin(axis=0)
    resp = np.zeros((centers.shape[0], XT.shape[1]))
    resp[labels, np.arange(XT.shape[1])] = 1.0
    return resp


def fit_gmm(X, n_components: int, rng: np.random.Generator | None, reg_covar: float = 1e-6,
            max_iter: int = 200, tol: float = 1e-6, n_init: int = 1,
            init_means: np.ndarray | None = None):
    """Fit a GMM by expectation-maximisation.

    Initialisation: k-means++ centres (or ``init_means``), hard assignment to the nearest centre,
    then one M-step. Each M-step adds ``reg_covar * I`` to every covariance so that no component
    collapses onto a point; the monitored objective is the mean log-likelihood per sample.

    Parameters
    ----------
    X : array_like, shape (n_samples, D)
    n_components : int
        ``K``; needs at least ``K`` distinct samples.
    rng : numpy.random.Generator or None
        Source of randomness (k-means++ seeding); not used (may be None) with ``init_means``.
    reg_covar : float
        Added to the diagonal of every covariance (units of X squared).
    max_iter, tol : int, float
        Stop when the mean log-likelihood improves by less than ``tol``.
    n_init : int
        Independent restarts; the best final log-likelihood wins. Every start is drawn before
        any EM runs (EM itself uses no randomness).
    init_means : ndarray, shape (K, D), optional
        Explicit starting centres instead of k-means++ (then ``n_init`` must be 1).

    Returns
    -------
    params : GMMParams
    history : ndarray, shape (n_iter,)
        Mean log-likelihood per sample after each E-step of the winning run.
    """
    X = _checked_samples(X, n_components)
    if init_means is not None:
        init_means = as_matrix("init_means", init_means, X.shape[1],
                               expected=f"({n_components}, {X.shape[1]})")
        if init_means.shape[0] != n_components or n_init != 1:
            raise ValueError(f"init_means must have {n_components} rows and n_init must be 1")
        starts = [init_means]
    else:
        starts = [kmeans_plusplus(X, n_components, rng) for _ in range(n_init)]
    return _best_em(X, starts, reg_covar, max_iter, tol)


def _checked_samples(X, n_components: int) -> np.ndarray:
    """``X`` as finite ``(n_samples, D)`` with at least ``n_components`` rows."""
    X = as_matrix("X", X)
    n_samples = X.shape[0]
    if not np.all(np.isfinite(X)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(X), axis=1))[0])
        raise ValueError(f"X must be finite: row {bad} of {n_samples} is {X[bad].tolist()}")
    if n_components < 1 or n_samples < n_components:
        raise ConvergenceError(
            f"cannot fit {n_components} components to {n_samples} samples")
    return X


def _best_em(X: np.ndarray, starts, reg_covar: float, max_iter: int, tol: float):
    """EM from each of ``starts`` (centres ``(K, D)``); the run with the best final mean
    log-likelihood: ``(params, history (n_iter,))``."""
    XT = np.ascontiguousarray(X.T)
    best = None
    for centers in starts:
        params = _m_step(XT, _hard_assignment(XT, centers), reg_covar)
        history = []
        # history[-1] is always the log-likelihood of the params this run returns.
        for iteration in range(max_iter + 1):
            log_joint = _log_joint_by_component(params, XT)
            peak = log_joint.max(axis=0)
            log_norm = peak + np.log(np.exp(log_joint - peak).sum(axis=0))
            history.append(float(log_norm.mean()))
            converged = len(history) > 1 and history[-1] - history[-2] < tol
            if converged or iteration == max_iter:
                break
            params = _m_step(XT, np.exp(log_joint - log_norm), reg_covar)
        if best is None or history[-1] > best[1][-1]:
            best = (params, history)
    return best[0], np.asarray(best[1])


def gmm_n_parameters(n_components: int, n_dims: int) -> int:
    """Free parameters of a full-covariance GMM: ``(K-1) + K D + K D (D+1) / 2``."""
    return (n_components - 1) + n_components * (n_dims + n_dims * (n_dims + 1) // 2)


def gmm_bic(params: GMMParams, X) -> float:
    """Bayesian information criterion ``-2 log L + p log n`` (lower is better)."""
    X = as_matrix("X", X, params.n_dims)
    log_likelihood = gmm_log_density(params, X).sum()
    n_params = gmm_n_parameters(params.n_components, params.n_dims)
    return float(-2.0 * log_likelihood + n_params * np.log(X.shape[0]))


def _bic_fit(X: np.ndarray, starts, reg_covar: float, max_iter: int, tol: float):
    """One candidate of :func:`select_n_components_bic`: ``(priors, means, covariances,
    history, bic)`` as plain arrays (what a worker process returns)."""
    params, history = _best_em(X, starts, reg_covar, max_iter, tol)
    return params.priors, params.means, params.covariances, history, gmm_bic(params, X)


def select_n_components_bic(X, candidates, rng: np.random.Generator, reg_covar: float = 1e-6,
                            max_iter: int = 200, tol: float = 1e-6, n_init: int = 1,
                            map_fn=map):
    """Fit one GMM per candidate ``K`` (:func:`fit_gmm`) and keep the lowest BIC.

    The k-means++ starts of every candidate are drawn from ``rng`` first, in the order of
    ``candidates``, exactly as fitting them one after another would draw them; the fits, which
    use no randomness, then run through ``map_fn`` (the builtin ``map``, or a parallel map with
    its semantics such as ``concurrent.futures.Executor.map``): the same result either way.

    Returns
    -------
    best_k : int
    params : GMMParams
        The winning fit.
    history : ndarray, shape (n_iter,)
        Its EM log-likelihood history (see :func:`fit_gmm`).
    bics : dict of int to float
        BIC of every candidate that could be fitted.
    """
    X = as_matrix("X", X)
    ks = [int(k) for k in candidates if k <= X.shape[0]]
    if not ks:
        raise ConvergenceError(f"no candidate K in {list(candidates)} fits {X.shape[0]} samples")
    for k in ks:
        _checked_samples(X, k)
    starts = [[kmeans_plusplus(X, k, rng) for _ in range(n_init)] for k in ks]
    fit = partial(_bic_fit, X, reg_covar=reg_covar, max_iter=max_iter, tol=tol)
    fits = dict(zip(ks, map_fn(fit, starts), strict=True))
    bics = {k: float(result[4]) for k, result in fits.items()}
    best_k = min(bics, key=bics.get)
    priors, means, covariances, history, _ = fits[best_k]
    return best_k, GMMParams(priors, means, covariances), np.asarray(history), bics


class GaussianMixture:
    """Estimator wrapper around :func:`fit_gmm` (scikit-learn conventions).

    Parameters
    ----------
    n_components : int or "bic"
        ``K``, or ``"bic"`` to choose it among ``bic_candidates``.
    reg_covar, max_iter, tol, n_init : see :func:`fit_gmm`.
    bic_candidates : sequence of int
    random_state : int or None
        Seed of the ``numpy.random.Generator`` created at each ``fit``.
    """

    def __init__(self, n_components=1, reg_covar=1e-6, max_iter=200, tol=1e-6, n_init=1,
                 bic_candidates=range(1, 11), random_state=None):
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.n_init = n_init
        self.bic_candidates = bic_candidates
        self.random_state = random_state

    def fit(self, X) -> GaussianMixture:
        """Fit to ``X (n_samples, D)``; sets ``params_`` and ``log_likelihood_history_``."""
        rng = np.random.default_rng(self.random_state)
        kwargs = dict(reg_covar=self.reg_covar, max_iter=self.max_iter, tol=self.tol,
                      n_init=self.n_init)
        if self.n_components == "bic":
            _, self.params_, self.log_likelihood_history_, self.bic_ = select_n_components_bic(
                X, self.bic_candidates, rng, **kwargs)
        else:
            self.params_, self.log_likelihood_history_ = fit_gmm(
                X, int(self.n_components), rng, **kwargs)
        return self

    def _fitted(self) -> GMMParams:
        if not hasattr(self, "params_"):
            raise NotFittedError(self)
        return self.params_

    def score_samples(self, X) -> np.ndarray:
        """Log-density of each sample, ``(n_samples,)``."""
        return gmm_log_density(self._fitted(), X)

    def predict_proba(self, X) -> np.ndarray:
        """Responsibilities, ``(n_samples, K)``."""
        return np.exp(gmm_log_responsibilities(self._fitted(), X))

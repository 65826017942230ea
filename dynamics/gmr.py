"""Gaussian mixture regression: condition any subset of a GMM's dimensions on any other.

For a joint GMM over ``[x_in, x_out]`` with component blocks ``mu_i, mu_o, S_ii, S_io, S_oo``,

    p(x_out | x_in) = sum_k h_k(x_in) N(x_out | c_k + W_k x_in, C_k),
    h_k(x_in)  = pi_k N(x_in | mu_i, S_ii) / sum_j pi_j N(x_in | mu_j, S_jj),
    W_k = S_oi S_ii^{-1},   c_k = mu_o - W_k mu_i,   C_k = S_oo - W_k S_io.

Its mean is ``m = sum_k h_k m_k`` and its covariance ``sum_k h_k (C_k + m_k m_k^T) - m m^T`` (law of
total covariance). :func:`gmr_conditioner` does every factorisation once; the query functions are
then a few matrix products, batched over queries, with ``*_one`` fast paths for the live loop.

Reference: H. G. Sung, *Gaussian mixture regression and classification*, PhD thesis, Rice
University, 2004; S. Calinon, *Robot Programming by Demonstration*, EPFL Press, 2009.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from ._checks import as_matrix, as_vector, check_dim, log_sum_exp, readonly
from .errors import ShapeError
from .gmm import GMMParams, cholesky_stack

__all__ = [
    "GMRConditioner",
    "gmr_conditioner",
    "gmr_log_weights",
    "gmr_mean",
    "gmr_predict",
    "gmr_log_density",
    "gmr_mean_one",
    "gmr_predict_one",
    "gmr_log_density_one",
]

_LOG_2PI = np.log(2.0 * np.pi)



@dataclass(frozen=True, eq=False)
class GMRConditioner:
    """A GMM conditioned on a subset of its dimensions, factorised once for fast queries.

    Attributes
    ----------
    in_idx, out_idx : ndarray of int, shapes (D_in,), (D_out,)
        Which dimensions of the joint GMM are inputs and outputs.
    log_priors : ndarray, shape (K,)
    in_means : ndarray, shape (K, D_in)
    in_chol_inv : ndarray, shape (K, D_in, D_in)
        Inverse lower Cholesky factors of the input marginals ``S_ii``.
    in_log_norm : ndarray, shape (K,)
        ``log pi_k - D_in/2 log 2 pi - 1/2 log det S_ii``.
    in_center : ndarray, shape (D_in,)
        Mean of the input means; the quadratic features are taken of ``x_in - in_center``.
    in_quad_weights : ndarray, shape (D_in (D_in + 1) / 2 + D_in + 1, K)
        ``log pi_k N(x_in | mu_i, S_ii) = phi(x_in - in_center) @ in_quad_weights[:, k]`` with
        ``phi(u) = [u_a u_b (a <= b), u, 1]``: the input log-densities of all components in one
        matrix product.
    gains : ndarray, shape (K, D_out, D_in)
        Regression matrices ``W_k``.
    offsets : ndarray, shape (K, D_out)
        ``c_k`` so that the component mean is ``c_k + W_k x_in``.
    cond_covariances : ndarray, shape (K, D_out, D_out)
        ``C_k``, independent of ``x_in``.
    cond_chol_inv : ndarray, shape (K, D_out, D_out)
        Inverse lower Cholesky factors of ``C_k``.
    cond_log_norm : ndarray, shape (K,)
        ``-D_out/2 log 2 pi - 1/2 log det C_k``.
    """

    in_idx: np.ndarray
    out_idx: np.ndarray
    log_priors: np.ndarray
    in_means: np.ndarray
    in_chol_inv: np.ndarray
    in_log_norm: np.ndarray
    in_center: np.ndarray
    in_quad_weights: np.ndarray
    gains: np.ndarray
    offsets: np.ndarray
    cond_covariances: np.ndarray
    cond_chol_inv: np.ndarray
    cond_log_norm: np.ndarray

    @property
    def n_components(self) -> int:
        return self.log_priors.shape[0]

    @property
    def n_in(self) -> int:
        return self.in_idx.shape[0]

    @property
    def n_out(self) -> int:
        return self.out_idx.shape[0]


def gmr_conditioner(params: GMMParams, in_idx, out_idx) -> GMRConditioner:
    """Factorise ``params`` for conditioning ``out_idx`` dimensions on ``in_idx`` dimensions.

    Parameters
    ----------
    params : GMMParams
        Joint mixture over ``D`` dimensions.
    in_idx, out_idx : sequence of int
        Disjoint subsets of ``range(D)``; together they need not cover every dimension (the
        others are marginalised out).
    """
    in_idx = check_dim("in_idx", in_idx, params.n_dims)
    out_idx = check_dim("out_idx", out_idx, params.n_dims)
    if set(in_idx.tolist()) & set(out_idx.tolist()):
        raise ValueError(f"in_idx {in_idx.tolist()} and out_idx {out_idx.tolist()} overlap")
    cov = params.covariances
    s_ii = cov[:, in_idx[:, None], in_idx[None, :]]
    s_oi = cov[:, out_idx[:, None], in_idx[None, :]]
    s_oo = cov[:, out_idx[:, None], out_idx[None, :]]
    in_chol = cholesky_stack(s_ii, "input marginal covariances")
    in_chol_inv = np.linalg.inv(in_chol)
    # W_k = S_oi S_ii^{-1} = (S_ii^{-1} S_io)^T, with S_ii^{-1} = L^{-T} L^{-1}.
    s_ii_inv = np.einsum("kji,kjl->kil", in_chol_inv, in_chol_inv)
    gains = s_oi @ s_ii_inv
    cond_cov = s_oo - gains @ s_oi.transpose(0, 2, 1)
    cond_cov = 0.5 * (cond_cov + cond_cov.transpose(0, 2, 1))
    cond_chol = cholesky_stack(cond_cov, "conditional covariances")
    in_means = params.means[:, in_idx]
    offsets = params.means[:, out_idx] - np.einsum("koi,ki->ko", gains, in_means)
    n_in, n_out = in_idx.size, out_idx.size
    in_log_det = 2.0 * np.log(np.diagonal(in_chol, axis1=1, axis2=2)).sum(axis=1)
    cond_log_det = 2.0 * np.log(np.diagonal(cond_chol, axis1=1, axis2=2)).sum(axis=1)
    log_priors = np.log(params.priors)
    in_log_norm = log_priors - 0.5 * (n_in * _LOG_2PI + in_log_det)
    in_center = in_means.mean(axis=0)
    return GMRConditioner(
        in_idx=readonly(in_idx, np.intp), out_idx=readonly(out_idx, np.intp),
        log_priors=readonly(log_priors), in_means=readonly(in_means),
        in_chol_inv=readonly(in_chol_inv),
        in_log_norm=readonly(in_log_norm), in_center=readonly(in_center),
        in_quad_weights=readonly(
            _quadratic_weights(s_ii_inv, in_means - in_center, in_log_norm)),
        gains=readonly(gains), offsets=readonly(offsets), cond_covariances=readonly(cond_cov),
        cond_chol_inv=readonly(np.linalg.inv(cond_chol)),
        cond_log_norm=readonly(-0.5 * (n_out * _LOG_2PI + cond_log_det)),
    )


def _quadratic_weights(precisions, means, log_norm):
    """Weights ``(m, K)`` so that ``phi(u) @ w_k = log_norm_k - 1/2 (u - mu_k)^T P_k (u - mu_k)``.

    Expanding the quadratic form: the coefficient of ``u_a u_b`` is ``-P_ab`` for ``a < b`` and
    ``-P_aa / 2`` on the diagonal, that of ``u_a`` is ``(P mu)_a``, and the constant is
    ``log_norm - mu^T P mu / 2``.
    """
    n_dims = means.shape[1]
    rows, cols = np.triu_indices(n_dims)
    quad = -precisions[:, rows, cols] * np.where(rows == cols, 0.5, 1.0)[None, :]
    p_mu = np.einsum("kab,kb->ka", precisions, means)
    const = log_norm - 0.5 * np.einsum("ka,ka->k", means, p_mu)
    return np.concatenate([quad, p_mu, const[:, None]], axis=1).T


@functools.cache
def _upper_triangle(n_dims: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n_dims)``, computed once per dimension (read-only)."""
    rows, cols = np.triu_indices(n_dims)
    return readonly(rows, np.intp), readonly(cols, np.intp)


def _quadratic_features(U: np.ndarray) -> np.ndarray:
    """``phi(u) = [u_a u_b (a <= b), u, 1]`` for the columns of ``U (D, n)``: ``(m, n)``.

    Samples run along the last axis so that every later reduction over components is an
    elementwise operation between contiguous rows (fast), not a short inner-axis reduction.
    """
    n_dims, n_samples = U.shape
    rows, cols = _upper_triangle(n_dims)
    features = np.empty((rows.size + n_dims + 1, n_samples))
    np.multiply(U[rows], U[cols], out=features[: rows.size])
    features[rows.size: rows.size + n_dims] = U
    features[-1] = 1.0
    return features


def _log_joint(cond: GMRConditioner, X_in: np.ndarray) -> np.ndarray:
    """``log pi_k N(x_in | mu_i, S_ii)`` as ``(K, n)``: one product with the quadratic features."""
    return cond.in_quad_weights.T @ _quadratic_features((X_in - cond.in_center).T)


def _unnormalised_weights(cond: GMRConditioner, X_in: np.ndarray) -> np.ndarray:
    """``exp(log pi_k N(x | .) - max_j log pi_j N(x | .))`` as ``(K, n)``.

    Shifting by the per-sample max keeps every exponent <= 0, so nothing overflows; dividing by
    the column sums gives ``h_k(x)``.
    """
    log_joint = _log_joint(cond, X_in)
    return np.exp(log_joint - log_joint.max(axis=0))


def _weights(cond: GMRConditioner, X_in: np.ndarray) -> np.ndarray:
    """``log h_k(x_in)``, ``(n, K)``, for an already-checked ``X_in`` (exact even where a
    weight underflows in linear space)."""
    log_joint = _log_joint(cond, X_in)
    return (log_joint - logsumexp(log_joint, axis=0)).T


def _stacked_affine(X: np.ndarray, matrices: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``M_k x_n + o_k`` for every sample and component as one BLAS product: ``(n, K, a)``."""
    n_components, n_rows, n_cols = matrices.shape
    out = X @ matrices.reshape(n_components * n_rows, n_cols).T
    return out.reshape(X.shape[0], n_components, n_rows) + offsets[None]


def gmr_log_weights(cond: GMRConditioner, X_in) -> np.ndarray:
    """Log responsibilities ``log h_k(x_in)`` of the input marginal, shape ``(n_samples, K)``."""
    return _weights(cond, as_matrix("X_in", X_in, cond.n_in))


def gmr_mean(cond: GMRConditioner, X_in) -> np.ndarray:
    """Conditional mean ``E[x_out | x_in]``, shape ``(n_samples, D_out)``."""
    X_in = as_matrix("X_in", X_in, cond.n_in)
    weights = _unnormalised_weights(cond, X_in)
    # sum_k h_k (c_k + W_k x) = (C^T e + sum_i x_i (W_:,:,i)^T e) / sum_k e_k, with e the
    # unnormalised weights: BLAS products over components, then elementwise rows over samples.
    mean = cond.offsets.T @ weights
    per_input = cond.gains.reshape(cond.n_components, -1).T @ weights
    per_input = per_input.reshape(cond.n_out, cond.n_in, -1)
    mean += np.einsum("oin,ni->on", per_input, X_in)
    return (mean / weights.sum(axis=0)).T


def gmr_predict(cond: GMRConditioner, X_in):
    """Conditional mean and covariance of ``x_out`` given each ``x_in``.

    Returns
    -------
    mean : ndarray, shape (n_samples, D_out)
    covariance : ndarray, shape (n_samples, D_out, D_out)
    """
    X_in = as_matrix("X_in", X_in, cond.n_in)
    weights = np.exp(_weights(cond, X_in))
    means = _stacked_affine(X_in, cond.gains, cond.offsets)
    mean = np.einsum("nk,nko->no", weights, means)
    centred = means - mean[:, None, :]
    second = (np.einsum("nk,kop->nop", weights, cond.cond_covariances)
              + np.einsum("nk,nko,nkp->nop", weights, centred, centred))
    return mean, second


def gmr_log_density(cond: GMRConditioner, X_in, X_out) -> np.ndarray:
    """Conditional log-density ``log p(x_out | x_in)`` of paired rows, shape ``(n_samples,)``."""
    X_in = as_matrix("X_in", X_in, cond.n_in)
    X_out = as_matrix("X_out", X_out, cond.n_out)
    if X_out.shape[0] != X_in.shape[0]:
        raise ShapeError("X_out", f"({X_in.shape[0]}, {cond.n_out})", X_out.shape)
    residual = X_out[:, None, :] - _stacked_affine(X_in, cond.gains, cond.offsets)
    z = np.einsum("kop,nkp->nko", cond.cond_chol_inv, residual)
    log_comp = cond.cond_log_norm[None, :] - 0.5 * np.einsum("nko,nko->nk", z, z)
    return logsumexp(_weights(cond, X_in) + log_comp, axis=1)


def _features_one(cond: GMRConditioner, x_in: np.ndarray) -> np.ndarray:
    return _quadratic_features((x_in - cond.in_center)[:, None])[:, 0]


def _weights_one(cond: GMRConditioner, x_in: np.ndarray) -> np.ndarray:
    log_joint = _features_one(cond, x_in) @ cond.in_quad_weights
    weights = np.exp(log_joint - log_joint.max())
    return weights / weights.sum()


def gmr_mean_one(cond: GMRConditioner, x_in) -> np.ndarray:
    """Fast path of :func:`gmr_mean` for a single query ``x_in (D_in,)``; returns ``(D_out,)``."""
    x_in = as_vector("x_in", x_in, cond.n_in)
    return _weights_one(cond, x_in) @ (cond.offsets + cond.gains @ x_in)


def gmr_predict_one(cond: GMRConditioner, x_in):
    """Fast path of :func:`gmr_predict` for one query: ``(D_out,)`` mean, ``(D_out, D_out)`` cov."""
    x_in = as_vector("x_in", x_in, cond.n_in)
    weights = _weights_one(cond, x_in)
    means = cond.offsets + cond.gains @ x_in
    mean = weights @ means
    centred = means - mean
    cov = np.tensordot(weights, cond.cond_covariances, axes=1) + (centred.T * weights) @ centred
    return mean, cov


def gmr_log_density_one(cond: GMRConditioner, x_in, x_out) -> float:
    """Fast path of :func:`gmr_log_density` for one ``(x_in, x_out)`` pair."""
    x_in = as_vector("x_in", x_in, cond.n_in)
    x_out = as_vector("x_out", x_out, cond.n_out)
    residual = x_out[None, :] - (cond.offsets + cond.gains @ x_in)
    z = (cond.cond_chol_inv @ residual[:, :, None])[:, :, 0]
    log_joint = _features_one(cond, x_in) @ cond.in_quad_weights
    log_comp = cond.cond_log_norm - 0.5 * (z * z).sum(axis=1)
    return log_sum_exp(log_joint + log_comp) - log_sum_exp(log_joint)

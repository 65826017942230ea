"""Stable Estimator of Dynamical Systems (SEDS), stable by construction.

A SEDS model is a first-order autonomous dynamical system in the frame of its attractor ``x*``,

    xdot = f(x) = sum_k h_k(x) A_k (x - x*),
    h_k(x) = pi_k N(x | mu_k, Sigma_k) / sum_j pi_j N(x | mu_j, Sigma_j),

i.e. the GMR readout of a GMM over ``[x, xdot]`` whose components satisfy ``Sigma_k^{xdot x} =
A_k Sigma_k^x`` and ``mu_k^{xdot} = A_k mu_k^x`` (so ``b_k = -A_k x*``). It is globally
asymptotically stable at ``x*`` when every ``A_k + A_k^T`` is negative definite: with
``V(x) = ||x - x*||^2``, ``dV/dt = sum_k h_k (x - x*)^T (A_k + A_k^T) (x - x*) < 0`` for
``x != x*``.

Unlike the MATLAB reference, which enforces this with a penalty or a constrained solver that can
stop on an infeasible point, every ``A_k`` here is *parameterised* to be stable:

    A_k = -(B_k B_k^T + margin/2 I) + (C_k - C_k^T),     B_k lower triangular, C_k strictly lower,

so ``A_k + A_k^T = -2 B_k B_k^T - margin I`` has every eigenvalue ``<= -margin`` for any value of
the free parameters, and an unconstrained quasi-Newton solver (L-BFGS) can be used. Both objectives
of the SEDS paper are available: ``"mse"`` (mean squared velocity error of the GMR readout) and
``"likelihood"`` (log-likelihood of ``[x, xdot]`` under the constrained joint GMM, whose velocity
noise covariances are then free parameters too).

References
----------
S. M. Khansari-Zadeh and A. Billard, "Learning stable nonlinear dynamical systems with Gaussian
mixture models", IEEE Transactions on Robotics 27(5), 2011.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.special import logsumexp

from ._checks import as_matrix, as_vector, log_sum_exp, readonly
from .errors import ConvergenceError, NotFittedError, ShapeError, StabilityError
from .gmm import GMMParams, cholesky_stack, fit_gmm, gaussian_log_pdf, kmeans_plusplus_rows

__all__ = [
    "SEDSParams",
    "SEDS",
    "Demonstrations",
    "preprocess_demonstrations",
    "seds_fit",
    "seds_initial_rows",
    "seds_velocity",
    "seds_velocity_one",
    "stable_matrix",
]

OBJECTIVES = ("mse", "likelihood")



@dataclass(frozen=True, eq=False)
class SEDSParams:
    """A learned SEDS model; validated once (shapes, SPD covariances, strict stability).

    Attributes
    ----------
    priors : ndarray, shape (K,)
        Mixing weights of the gating GMM.
    means : ndarray, shape (K, D)
        Gating means, in the attractor frame (units of x).
    covariances : ndarray, shape (K, D, D)
        Gating covariances ``Sigma_k^x`` (units of x squared).
    A : ndarray, shape (K, D, D)
        Linear dynamics of each component (1/s); every ``A_k + A_k^T`` negative definite.
    velocity_covariances : ndarray, shape (K, D, D)
        Residual velocity covariance of each component ``Sigma_k^{xdot} - A_k Sigma_k^x A_k^T``
        ((units/s)^2): together with the rest it defines the joint GMM over ``[x, xdot]``.
    attractor : ndarray, shape (D,)
        ``x*`` in the world frame (units of x).
    gating_chol_inv : ndarray, shape (K, D, D)
        Derived in ``__post_init__``, read-only: inverse Cholesky factors of the gating
        covariances, so that evaluating ``f`` needs no factorisation.
    gating_log_norm : ndarray, shape (K,)
        Derived: ``log pi_k - 1/2 log det(2 pi Sigma_k^x)``.
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    A: np.ndarray
    velocity_covariances: np.ndarray
    attractor: np.ndarray
    gating_chol_inv: np.ndarray = field(init=False, repr=False)
    gating_log_norm: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        gating = GMMParams(self.priors, self.means, self.covariances)
        n_components, n_dims = gating.n_components, gating.n_dims
        for name in ("A", "velocity_covariances"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (n_components, n_dims, n_dims):
                raise ShapeError(name, f"({n_components}, {n_dims}, {n_dims})", value.shape)
        attractor = as_vector("attractor", self.attractor, n_dims)
        A = np.asarray(self.A, dtype=np.float64)
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(attractor))):
            raise ValueError("A and attractor must be finite")
        velocity_covariances = np.asarray(self.velocity_covariances, dtype=np.float64)
        cholesky_stack(velocity_covariances, "velocity_covariances")
        max_eig = float(np.linalg.eigvalsh(A + A.transpose(0, 2, 1)).max())
        if not max_eig < 0.0:
            raise StabilityError(
                f"unstable SEDS parameters: largest eigenvalue of A_k + A_k^T is {max_eig:.3g} "
                "(must be < 0)", max_eig)
        object.__setattr__(self, "priors", gating.priors)
        object.__setattr__(self, "means", gating.means)
        object.__setattr__(self, "covariances", gating.covariances)
        object.__setattr__(self, "A", readonly(A))
        object.__setattr__(self, "velocity_covariances", readonly(velocity_covariances))
        object.__setattr__(self, "attractor", readonly(attractor))
        chol = np.linalg.cholesky(gating.covariances)
        object.__setattr__(self, "gating_chol_inv", readonly(np.linalg.inv(chol)))
        log_det = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        object.__setattr__(self, "gating_log_norm", readonly(
            np.log(gating.priors) - log_det - 0.5 * n_dims * np.log(2.0 * np.pi)))

    @property
    def n_components(self) -> int:
        return self.priors.shape[0]

    @property
    def n_dims(self) -> int:
        return self.means.shape[1]

    @property
    def max_sym_eigenvalue(self) -> float:
        """Largest eigenvalue of any ``A_k + A_k^T`` (1/s); negative by construction."""
        return float(np.linalg.eigvalsh(self.A + self.A.transpose(0, 2, 1)).max())

    @property
    def gating(self) -> GMMParams:
        """The position GMM ``(pi_k, mu_k, Sigma_k^x)`` in the attractor frame."""
        return GMMParams(self.priors, self.means, self.covariances)

    def joint_gmm(self) -> GMMParams:
        """The equivalent GMM over ``[x - x*, xdot]`` (``2 D`` dimensions).

        Its GMR readout of ``xdot`` given ``x - x*`` is exactly :func:`seds_velocity`.
        """
        sxx = self.covariances
        svx = self.A @ sxx
        svv = svx @ self.A.transpose(0, 2, 1) + self.velocity_covariances
        top = np.concatenate([sxx, svx.transpose(0, 2, 1)], axis=2)
        bottom = np.concatenate([svx, svv], axis=2)
        cov = np.concatenate([top, bottom], axis=1)
        cov = 0.5 * (cov + cov.transpose(0, 2, 1))
        means = np.concatenate([self.means, np.einsum("kde,ke->kd", self.A, self.means)], axis=1)
        return GMMParams(self.priors, means, cov)


def seds_velocity(params: SEDSParams, X) -> np.ndarray:
    """Velocity ``f(x)`` at world positions ``X (n_samples, D)``; returns ``(n_samples, D)``."""
    X = as_matrix("X", X, params.n_dims)
    x = X - params.attractor
    shifted = np.einsum("kde,ke->kd", params.gating_chol_inv, params.means)
    z = np.einsum("kde,ne->nkd", params.gating_chol_inv, x) - shifted[None]
    log_gate = params.gating_log_norm[None, :] - 0.5 * np.einsum("nkd,nkd->nk", z, z)
    gate = np.exp(log_gate - logsumexp(log_gate, axis=1, keepdims=True))
    return np.einsum("nk,kde,ne->nd", gate, params.A, x)


def seds_velocity_one(params: SEDSParams, x) -> np.ndarray:
    """Fast path of :func:`seds_velocity` for one world position ``x (D,)``; returns ``(D,)``."""
    x = as_vector("x", x, params.n_dims) - params.attractor
    z = (params.gating_chol_inv @ (x[None, :] - params.means)[:, :, None])[:, :, 0]
    log_gate = params.gating_log_norm - 0.5 * (z * z).sum(axis=1)
    gate = np.exp(log_gate - log_sum_exp(log_gate))
    return gate @ (params.A @ x)


def stable_matrix(B: np.ndarray, C: np.ndarray, margin: float) -> np.ndarray:
    """``A = -(B B^T + margin/2 I) + (C - C^T)``; ``A + A^T <= -margin I`` for any ``B, C``.

    ``B, C`` have shape ``(..., D, D)`` (only the lower / strictly lower triangles matter).
    """
    n_dims = B.shape[-1]
    sym = B @ np.swapaxes(B, -1, -2) + 0.5 * margin * np.eye(n_dims)
    return -sym + (C - np.swapaxes(C, -1, -2))


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """Preprocessed demonstrations, stacked: what :func:`seds_fit` learns from.

    Attributes
    ----------
    X : ndarray, shape (n_samples, D)
        Positions in the world frame.
    Xdot : ndarray, shape (n_samples, D)
        Velocities (units/s).
    attractor : ndarray, shape (D,)
        Mean end point of the demonstrations.
    starts : ndarray, shape (n_demos,)
        Row in ``X`` where each demonstration begins.
    """

    X: np.ndarray
    Xdot: np.ndarray
    attractor: np.ndarray
    starts: np.ndarray


def preprocess_demonstrations(trajectories, times, still_speed: float = 0.0) -> Demonstrations:
    """Finite-difference velocities, drop still samples, shift every demo to the common attractor.

    As the SEDS reference (``preprocess_demos``): velocities are forward differences
    ``(x_{t+1} - x_t) / (t_{t+1} - t_t)``; leading and trailing samples slower than
    ``still_speed`` are dropped; each demonstration is translated so that its last point lands
    on the attractor, the mean of the last points; the last sample of each demo gets zero velocity.

    Parameters
    ----------
    trajectories : sequence of ndarray, each (n_steps_i, D)
        Positions (units of x), at least 2 samples each, no NaN.
    times : sequence of ndarray, each (n_steps_i,), or float
        Timestamps (s) of each trajectory, strictly increasing, or one constant time step.
    still_speed : float
        Speed (units/s) under which leading/trailing samples count as still.
    """
    trajectories = [as_matrix(f"trajectories[{i}]", traj) for i, traj in enumerate(trajectories)]
    if not trajectories:
        raise ValueError("no demonstrations given")
    n_dims = trajectories[0].shape[1]
    pieces_x, pieces_v, ends = [], [], []
    for i, traj in enumerate(trajectories):
        if traj.shape[1] != n_dims:
            raise ShapeError(f"trajectories[{i}]", f"(n_steps, {n_dims})", traj.shape)
        if np.isscalar(times):
            t = float(times) * np.arange(traj.shape[0])
        else:
            t = as_vector(f"times[{i}]", times[i], traj.shape[0])
        if traj.shape[0] < 2 or not np.all(np.isfinite(traj)):
            raise ValueError(f"trajectories[{i}]: needs >= 2 finite samples")
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            raise ValueError(f"times[{i}]: timestamps must be strictly increasing")
        speed = np.linalg.norm(np.diff(traj, axis=0), axis=1) / dt
        moving = np.flatnonzero(speed > still_speed)
        if moving.size == 0:
            raise ValueError(f"trajectories[{i}]: never moves faster than {still_speed}")
        keep = slice(moving[0], moving[-1] + 2)
        traj, t = traj[keep], t[keep]
        vel = np.zeros_like(traj)
        vel[:-1] = np.diff(traj, axis=0) / np.diff(t)[:, None]
        pieces_x.append(traj - traj[-1])
        pieces_v.append(vel)
        ends.append(traj[-1])
    attractor = np.mean(ends, axis=0)
    lengths = np.array([piece.shape[0] for piece in pieces_x])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return Demonstrations(np.concatenate(pieces_x) + attractor, np.concatenate(pieces_v),
                          attractor, starts)


# --- the optimisation problem ------------------------------------------------------------------


class _Layout:
    """Packs SEDS parameters into one flat vector and back (scaled, attractor-frame units).

    Vector blocks: prior logits (K), means (K, D), gating Cholesky factors with log diagonal
    (K, D(D+1)/2), B_k lower triangles (K, D(D+1)/2), C_k strict lower triangles
    (K, D(D-1)/2), and for the likelihood objective velocity-noise Cholesky factors (K, D(D+1)/2).
    """

    def __init__(self, n_components: int, n_dims: int, with_noise: bool):
        self.K, self.D, self.with_noise = n_components, n_dims, with_noise
        self.tril = np.tril_indices(n_dims)
        self.strict = np.tril_indices(n_dims, -1)
        self.diag_in_tril = np.flatnonzero(self.tril[0] == self.tril[1])
        n_tril, n_strict = len(self.tril[0]), len(self.strict[0])
        sizes = [n_components, n_components * n_dims, n_components * n_tril,
                 n_components * n_tril, n_components * n_strict]
        if with_noise:
            sizes.append(n_components * n_tril)
        self.bounds = np.concatenate([[0], np.cumsum(sizes)])

    @property
    def size(self) -> int:
        return int(self.bounds[-1])

    def _block(self, theta, i, shape):
        return theta[self.bounds[i]:self.bounds[i + 1]].reshape(shape)

    def _tri(self, values, log_diag: bool):
        out = np.zeros((self.K, self.D, self.D))
        vals = values.copy()
        if log_diag:
            vals[:, self.diag_in_tril] = np.exp(vals[:, self.diag_in_tril])
        out[:, self.tril[0], self.tril[1]] = vals
        return out

    def unpack(self, theta):
        n_tril = len(self.tril[0])
        logits = self._block(theta, 0, (self.K,))
        means = self._block(theta, 1, (self.K, self.D))
        L = self._tri(self._block(theta, 2, (self.K, n_tril)), log_diag=True)
        B = self._tri(self._block(theta, 3, (self.K, n_tril)), log_diag=False)
        C = np.zeros((self.K, self.D, self.D))
        C[:, self.strict[0], self.strict[1]] = self._block(theta, 4, (self.K, -1))
        N = (self._tri(self._block(theta, 5, (self.K, n_tril)), log_diag=True)
             if self.with_noise else None)
        return logits, means, L, B, C, N

    def pack(self, logits, means, L, B, C, N=None):
        def tri(M, log_diag):
            vals = M[:, self.tril[0], self.tril[1]].copy()
            if log_diag:
                vals[:, self.diag_in_tril] = np.log(vals[:, self.diag_in_tril])
            return vals.ravel()
        parts = [logits, means.ravel(), tri(L, True), tri(B, False),
                 C[:, self.strict[0], self.strict[1]].ravel()]
        if self.with_noise:
            parts.append(tri(N, True))
        return np.concatenate(parts)

    def pack_gradient(self, g_logits, g_means, g_L, L, g_B, g_C, g_N=None, N=None):
        """Gradients w.r.t. the matrices -> gradient w.r.t. the flat vector (chain rule on the
        log-diagonal and triangular structure)."""
        def tri(G, M):
            vals = G[:, self.tril[0], self.tril[1]].copy()
            if M is not None:
                vals[:, self.diag_in_tril] *= M[:, self.tril[0], self.tril[1]][:, self.diag_in_tril]
            return vals.ravel()
        parts = [g_logits, g_means.ravel(), tri(g_L, L), tri(g_B, None),
                 g_C[:, self.strict[0], self.strict[1]].ravel()]
        if self.with_noise:
            parts.append(tri(g_N, N))
        return np.concatenate(parts)


# The objective works component-major with samples last: arrays ``(K, D, n)``, so that every
# per-component product is one batched BLAS call over contiguous rows and every reduction over
# the D = 2 or 3 coordinates adds whole rows (3x faster than the sample-major layout).


def _log_normalise(a):
    """Column-wise ``a - logsumexp(a)`` and ``logsumexp(a)`` over components, ``a (K, n)``."""
    peak = a.max(axis=0)
    log_norm = peak + np.log(np.exp(a - peak).sum(axis=0))
    return a - log_norm, log_norm


def _gaussian_terms(XT, means, cov):
    """Log-densities ``(K, n)``, ``P_k (x_n - mu_k)`` ``(K, D, n)`` and precisions ``(K, D, D)``
    of samples ``XT (D, n)``."""
    n_dims = XT.shape[0]
    chol = np.linalg.cholesky(cov)
    precision = np.linalg.inv(cov)
    precision = 0.5 * (precision + precision.transpose(0, 2, 1))
    delta = XT[None, :, :] - means[:, :, None]
    p_delta = precision @ delta
    maha = (delta * p_delta).sum(axis=1)
    log_det = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    log_pdf = -0.5 * (maha + log_det[:, None] + n_dims * np.log(2.0 * np.pi))
    return log_pdf, p_delta, precision


def _cov_gradient(q, p_delta, precision):
    """d objective / d Sigma_k for ``log N`` terms weighted by ``q (K, n)``: symmetric (K, D, D),
    and the weighted terms ``q_kn P_k (x_n - mu_k)`` ``(K, D, n)``.

    Uses ``d log N / d Sigma = 1/2 (P d d^T P - P)``.
    """
    weighted = q[:, None, :] * p_delta
    outer = weighted @ p_delta.transpose(0, 2, 1)
    return 0.5 * (outer - q.sum(axis=1)[:, None, None] * precision), weighted


def _mean_cosine(F, V, floor=1e-6):
    """Mean cosine between predicted ``F`` and demonstrated ``V`` over rows with ``v != 0``, and
    its gradient w.r.t. ``F``: ``d cos/d f = v / (|f| |v|) - cos f / |f|^2`` (``|f|`` floored)."""
    speed_v = np.linalg.norm(V, axis=1)
    usable = speed_v > floor
    speed_f = np.maximum(np.linalg.norm(F, axis=1), floor)
    n_usable = max(int(usable.sum()), 1)
    unit_v = np.where(usable[:, None], V / np.maximum(speed_v, floor)[:, None], 0.0)
    cosine = (F * unit_v).sum(axis=1) / speed_f
    grad = (unit_v / speed_f[:, None] - cosine[:, None] * F / speed_f[:, None] ** 2) / n_usable
    return float(cosine[usable].sum() / n_usable), grad


def _objective(theta, layout: _Layout, X, V, objective, margin, reg, velocity_scale,
               direction_weight=0.0):
    """Objective and gradient in scaled attractor-frame units (see the module docstring).

    ``mse``: ``J = mean_n ||f(x_n) - v_n||^2 / velocity_scale
    + direction_weight * mean_n (1 - cos(f(x_n), v_n))`` (the mean over samples with v != 0).
    ``likelihood``: ``J = -mean_n log sum_k pi_k N(x_n|mu_k,S_k) N(v_n|A_k x_n, E_k)``.
    Gradients follow from ``d log N(x|mu,S)/d mu = P (x - mu)``, the covariance identity in
    :func:`_cov_gradient`, ``S = L L^T => dJ/dL = 2 (dJ/dS) L`` and
    ``A = -(B B^T) + (C - C^T) + const => dJ/dB = -(G + G^T) B, dJ/dC = G - G^T``.
    """
    logits, means, L, B, C, Nchol = layout.unpack(theta)
    n_samples, n_dims = X.shape
    XT, VT = np.ascontiguousarray(X.T), np.ascontiguousarray(V.T)
    eye = np.eye(n_dims)
    log_priors = logits - log_sum_exp(logits)
    priors = np.exp(log_priors)
    cov = L @ L.transpose(0, 2, 1) + reg * eye
    A = stable_matrix(B, C, margin)
    log_gauss, p_delta, precision = _gaussian_terms(XT, means, cov)
    # A_k x_n for every component and sample: (K, D, n).
    Y = A @ XT
    if objective == "mse":
        log_gate, _ = _log_normalise(log_priors[:, None] + log_gauss)
        gate = np.exp(log_gate)
        f = (gate[:, None, :] * Y).sum(axis=0).T
        residual = f - V
        value = float((residual ** 2).sum() / (n_samples * velocity_scale))
        g_f = 2.0 * residual / (n_samples * velocity_scale)
        if direction_weight > 0.0:
            cos_value, g_cos = _mean_cosine(f, V)
            value += direction_weight * (1.0 - cos_value)
            g_f -= direction_weight * g_cos
        g_fT = np.ascontiguousarray(g_f.T)
        g_A = (gate[:, None, :] * g_fT[None]) @ X
        e = (Y * g_fT[None]).sum(axis=1)
        q = gate * (e - (gate * e).sum(axis=0))
        g_N = None
    else:
        noise = Nchol @ Nchol.transpose(0, 2, 1) + reg * eye
        eps = VT[None, :, :] - Y
        noise_chol = np.linalg.cholesky(noise)
        noise_inv = np.linalg.inv(noise)
        noise_inv = 0.5 * (noise_inv + noise_inv.transpose(0, 2, 1))
        q_eps = noise_inv @ eps
        log_vel = (-0.5 * (eps * q_eps).sum(axis=1)
                   - np.log(np.diagonal(noise_chol, axis1=1, axis2=2)).sum(axis=1)[:, None]
                   - 0.5 * n_dims * np.log(2.0 * np.pi))
        log_post, log_norm = _log_normalise(log_priors[:, None] + log_gauss + log_vel)
        value = float(-log_norm.mean())
        q = -np.exp(log_post) / n_samples
        g_noise, weighted_eps = _cov_gradient(q, q_eps, noise_inv)
        g_A = weighted_eps @ X
        g_N = 2.0 * g_noise @ Nchol
    g_logits = q.sum(axis=1) - priors * q.sum()
    g_cov, weighted_delta = _cov_gradient(q, p_delta, precision)
    g_means = weighted_delta.sum(axis=2)
    g_L = 2.0 * g_cov @ L
    g_B = -(g_A + g_A.transpose(0, 2, 1)) @ B
    g_C = g_A - g_A.transpose(0, 2, 1)
    return value, layout.pack_gradient(g_logits, g_means, g_L, L, g_B, g_C, g_N, Nchol)


def _clip_spd(M, floor):
    """Eigenvalue floor for a stack of symmetric matrices, ``(K, D, D)``."""
    w, U = np.linalg.eigh(0.5 * (M + M.transpose(0, 2, 1)))
    return np.einsum("kij,kj,klj->kil", U, np.maximum(w, floor), U)


def _initial_theta(layout, Xs, Vs, n_components, rows, margin, reg, reg_covar):
    """Start from EM on ``[x, xdot]`` begun at the samples ``rows``, with each ``A_k``
    projected onto the stable set."""
    n_dims = Xs.shape[1]
    joint_data = np.hstack([Xs, Vs])
    joint, _ = fit_gmm(joint_data, n_components, None, reg_covar=reg_covar,
                       init_means=joint_data[rows])
    x_idx, v_idx = slice(0, n_dims), slice(n_dims, 2 * n_dims)
    sxx = joint.covariances[:, x_idx, x_idx]
    svx = joint.covariances[:, v_idx, x_idx]
    svv = joint.covariances[:, v_idx, v_idx]
    A0 = svx @ np.linalg.inv(sxx)
    noise = svv - A0 @ svx.transpose(0, 2, 1)
    # Frobenius projection onto {A : A + A^T <= -margin I}: clip the symmetric part's spectrum,
    # keep the skew part (the two parts are orthogonal).
    sym = 0.5 * (A0 + A0.transpose(0, 2, 1))
    skew = 0.5 * (A0 - A0.transpose(0, 2, 1))
    neg_sym = _clip_spd(-sym - 0.5 * margin * np.eye(n_dims), 1e-6)
    B = np.linalg.cholesky(neg_sym)
    C = np.tril(skew, -1)
    L = np.linalg.cholesky(_clip_spd(sxx - reg * np.eye(n_dims), reg))
    logits = np.log(joint.priors)
    N = (np.linalg.cholesky(_clip_spd(noise - reg * np.eye(n_dims), reg))
         if layout.with_noise else None)
    return layout.pack(logits, joint.means[:, x_idx], L, B, C, N)


def _scaled_problem(X, Xdot, n_components: int, attractor):
    """Checked demonstrations in the fit's units: ``Xs, Vs (n, D)`` (attractor frame, positions
    of unit RMS norm; ``A`` in 1/s is unchanged by this scaling), the scale and the
    attractor."""
    X = as_matrix("X", X)
    n_samples, n_dims = X.shape
    Xdot = as_matrix("Xdot", Xdot, n_dims, expected=f"({n_samples}, {n_dims})")
    if Xdot.shape[0] != n_samples:
        raise ShapeError("Xdot", f"({n_samples}, {n_dims})", Xdot.shape)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Xdot))):
        raise ValueError("X and Xdot must be finite")
    attractor = np.zeros(n_dims) if attractor is None else as_vector("attractor", attractor,
                                                                     n_dims)
    if n_samples < 2 * n_components:
        raise ConvergenceError(f"{n_samples} samples are too few for {n_components} components")
    x = X - attractor
    scale = float(np.sqrt((x ** 2).sum(axis=1).mean())) or 1.0
    return x / scale, Xdot / scale, scale, attractor


def seds_initial_rows(X, Xdot, n_components: int, rng: np.random.Generator, attractor=None
                      ) -> np.ndarray:
    """The demonstration rows ``(K,)`` whose ``[x, xdot]`` start the EM initialisation of
    :func:`seds_fit`: the k-means++ draw it makes from ``rng`` when it is not given them.

    Drawing them first and passing them as ``init_rows`` gives the same fit, without ``rng``:
    the fits of several models can then run in any order, or in parallel, and still consume
    one generator exactly as fitting them one after another would.
    """
    Xs, Vs, _, _ = _scaled_problem(X, Xdot, n_components, attractor)
    return kmeans_plusplus_rows(np.hstack([Xs, Vs]), n_components, rng)


def seds_fit(X, Xdot, n_components: int, rng: np.random.Generator | None, attractor=None,
             objective: str = "mse", stability_margin: float = 1e-2, reg: float = 1e-4,
             reg_covar: float = 1e-6, max_iter: int = 500, tol: float = 1e-9,
             direction_weight: float = 0.0, init_rows=None):
    """Fit a SEDS model to positions and velocities.

    Parameters
    ----------
    X, Xdot : array_like, shape (n_samples, D)
        World positions (units) and velocities (units/s), e.g. from
        :func:`preprocess_demonstrations`. Samples at the attractor carry no information and may
        be kept.
    n_components : int
        ``K``.
    rng : numpy.random.Generator or None
        Seeds the EM initialisation; the fit is deterministic given its state. Not used (may be
        None) with ``init_rows``.
    attractor : array_like, shape (D,), optional
        ``x*`` (default: the origin, i.e. ``X`` is already in the attractor frame).
    objective : {"mse", "likelihood"}
    stability_margin : float
        Every eigenvalue of ``A_k + A_k^T`` is ``<= -stability_margin`` (1/s).
    reg : float
        Floor added to gating (and noise) covariances, relative to the data scale squared:
        ``Sigma_k = L_k L_k^T + reg * scale^2 I``; keeps every component non-degenerate.
    reg_covar : float
        EM regularisation of the initial joint GMM (scaled units).
    max_iter, tol : int, float
        L-BFGS iteration limit and relative objective tolerance.
    direction_weight : float
        ``mse`` only: weight of the added term ``mean_n (1 - cos(f(x_n), v_n))`` (over samples
        with non-zero velocity), which favours the right direction where speed is low.
    init_rows : array_like of int, shape (K,), optional
        The rows that start the EM initialisation, as :func:`seds_initial_rows` draws them.

    Returns
    -------
    params : SEDSParams
    info : dict
        ``objective`` (final value, scaled units), ``n_iter``, ``converged`` (bool),
        ``message``.
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    Xs, Vs, scale, attractor = _scaled_problem(X, Xdot, n_components, attractor)
    n_samples, n_dims = Xs.shape
    if init_rows is None:
        init_rows = kmeans_plusplus_rows(np.hstack([Xs, Vs]), n_components, rng)
    init_rows = np.asarray(init_rows)
    if (init_rows.shape != (n_components,) or init_rows.dtype.kind not in "iu"
            or init_rows.min() < 0 or init_rows.max() >= n_samples):
        raise ValueError(f"init_rows must be {n_components} row indices into the "
                         f"{n_samples} samples, got {init_rows.tolist()}")
    velocity_scale = float((Vs ** 2).sum(axis=1).mean()) or 1.0
    layout = _Layout(n_components, n_dims, with_noise=objective == "likelihood")
    theta0 = _initial_theta(layout, Xs, Vs, n_components, init_rows, stability_margin, reg,
                            reg_covar)
    result = minimize(_objective, theta0, jac=True, method="L-BFGS-B",
                      args=(layout, Xs, Vs, objective, stability_margin, reg, velocity_scale,
                            direction_weight),
                      options={"maxiter": max_iter, "ftol": tol, "gtol": 1e-8})
    logits, means, L, B, C, Nchol = layout.unpack(result.x)
    eye = np.eye(n_dims)
    A = stable_matrix(B, C, stability_margin)
    cov = L @ L.transpose(0, 2, 1) + reg * eye
    priors = np.exp(logits - logsumexp(logits))
    if objective == "likelihood":
        noise = Nchol @ Nchol.transpose(0, 2, 1) + reg * eye
    else:
        noise = _residual_noise(Xs, Vs, priors, means, cov, A, reg)
    params = SEDSParams(priors=priors, means=means * scale, covariances=cov * scale ** 2, A=A,
                        velocity_covariances=noise * scale ** 2, attractor=attractor)
    info = {"objective": float(result.fun), "n_iter": int(result.nit),
            "converged": bool(result.success), "message": str(result.message)}
    return params, info


def _residual_noise(Xs, Vs, priors, means, cov, A, reg):
    """Responsibility-weighted covariance of ``v - A_k x`` per component (scaled units)."""
    log_gate = np.log(priors)[None, :] + gaussian_log_pdf(Xs, means, np.linalg.cholesky(cov))
    gate = np.exp(log_gate - logsumexp(log_gate, axis=1, keepdims=True))
    eps = Vs[:, None, :] - np.einsum("kde,ne->nkd", A, Xs)
    weight = gate.sum(axis=0) + 1e-12
    noise = np.einsum("nk,nkd,nke->kde", gate, eps, eps) / weight[:, None, None]
    return noise + reg * np.eye(Xs.shape[1])


class SEDS:
    """SEDS estimator (scikit-learn conventions): hyperparameters in ``__init__``, ``fit``.

    Parameters
    ----------
    n_components : int
    objective : {"mse", "likelihood"}
    direction_weight, stability_margin, reg, reg_covar, max_iter, tol : see :func:`seds_fit`.
    random_state : int or None
        Seed of the ``numpy.random.Generator`` created at every ``fit``.

    Attributes
    ----------
    params_ : SEDSParams
    fit_info_ : dict
    """

    def __init__(self, n_components=6, objective="mse", direction_weight=0.0,
                 stability_margin=1e-2, reg=1e-4, reg_covar=1e-6, max_iter=500, tol=1e-9,
                 random_state=None):
        self.n_components = n_components
        self.objective = objective
        self.direction_weight = direction_weight
        self.stability_margin = stability_margin
        self.reg = reg
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.random_state = random_state

    def fit(self, X, Xdot, attractor=None) -> SEDS:
        """Fit to positions ``X`` and velocities ``Xdot`` ``(n_samples, D)``; returns self."""
        self.params_, self.fit_info_ = seds_fit(
            X, Xdot, int(self.n_components), np.random.default_rng(self.random_state),
            attractor=attractor, objective=self.objective, direction_weight=self.direction_weight,
            stability_margin=self.stability_margin, reg=self.reg, reg_covar=self.reg_covar,
            max_iter=self.max_iter, tol=self.tol)
        return self

    def predict(self, X) -> np.ndarray:
        """Velocities ``f(x)`` at world positions ``X (n_samples, D)`` (units/s)."""
        if not hasattr(self, "params_"):
            raise NotFittedError(self)
        return seds_velocity(self.params_, X)

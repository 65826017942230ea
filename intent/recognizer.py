"""Handover-vs-place recognition: a calibrated sequential log-likelihood ratio (Wald's SPRT).

Each leader action has a SEDS model; its joint GMM over ``[x - x*, xdot]`` read out by GMR gives
the per-sample likelihood of the filtered velocity given the filtered position, in the frame of
that action's own attractor,

    l_a(x, v) = log p_a(v | x - x*_a) = log sum_k h_k(x) N(v | A_k (x - x*_a), c_a E_k),

with ``c_a`` a covariance inflation calibrated on held-out trials (see :mod:`intent.training`).
The evidence of one sample is the clipped difference ``d = clip(l_h - l_p, -clip, clip)``; it is
accumulated only while the hand moves, after multiplication by ``evidence_scale``:

    S_n = S_{n-1} + evidence_scale * d_n.

Successive 120 Hz samples are strongly correlated, so the sum of raw per-sample terms is
overconfident by about the integrated autocorrelation time ``tau`` of ``d`` (the variance of a sum
of ``n`` correlated terms is ``n tau var(d)`` instead of ``n var(d)``); ``evidence_scale = 1 /
tau``, measured on held-out training trials, turns ``S`` back into an honest log-likelihood
ratio. Wald's thresholds for a target rate ``alpha`` of placements taken for handovers and
``beta`` of handovers taken for placements are ``upper = log((1 - beta) / alpha)`` and ``lower =
log(beta / (1 - alpha))``; the decision moves to ``handover`` when ``S >= upper`` and to
``place`` when ``S <= lower``. ``S`` is kept within ``[lower, upper]`` (reflecting boundaries, as
in Page's CUSUM): evidence beyond a threshold adds nothing, so reversing a decision always takes
exactly the evidence of the gap between the thresholds (the hysteresis), however long the hand
moved before.

Reference: A. Wald, "Sequential tests of statistical hypotheses", Ann. Math. Statist. 16(2),
1945.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynamics.gmr import GMRConditioner, gmr_conditioner, gmr_log_density, gmr_log_density_one
from dynamics.seds import SEDSParams

__all__ = [
    "DECISIONS",
    "LeaderModel",
    "RecognizerConfig",
    "RecognizerState",
    "leader_log_likelihood",
    "leader_log_likelihood_batch",
    "sprt_thresholds",
    "integrated_autocorrelation_time",
    "recognizer_initial_state",
    "recognizer_step",
]

DECISIONS = ("undecided", "handover", "place")


@dataclass(frozen=True, eq=False)
class LeaderModel:
    """One leader action: its DS and the likelihood readout built from it.

    Attributes
    ----------
    ds : SEDSParams
        The action's DS (world frame, attractor = the action's mean end point).
    covariance_inflation : float
        ``c_a`` multiplying every velocity covariance ``E_k`` of the joint GMM (>= 1 after
        calibration; 1 = the training residuals).
    readout : GMRConditioner
        Derived: ``p(v | x - x*)`` of the inflated joint GMM.
    """

    ds: SEDSParams
    covariance_inflation: float = 1.0
    readout: GMRConditioner = field(init=False, repr=False)

    def __post_init__(self):
        if not (np.isfinite(self.covariance_inflation) and self.covariance_inflation > 0):
            raise ValueError(f"covariance_inflation must be > 0, got {self.covariance_inflation}")
        inflated = SEDSParams(self.ds.priors, self.ds.means, self.ds.covariances, self.ds.A,
                              self.covariance_inflation * self.ds.velocity_covariances,
                              self.ds.attractor)
        n = self.ds.n_dims
        object.__setattr__(self, "readout", gmr_conditioner(
            inflated.joint_gmm(), list(range(n)), list(range(n, 2 * n))))


def leader_log_likelihood(model: LeaderModel, position, velocity) -> float:
    """``log p_a(v | x)`` for one sample: position (m, world) and velocity (m/s), each ``(3,)``."""
    return gmr_log_density_one(model.readout, np.asarray(position) - model.ds.attractor,
                               velocity)


def leader_log_likelihood_batch(model: LeaderModel, positions, velocities) -> np.ndarray:
    """:func:`leader_log_likelihood` for rows ``(n, 3)``; returns ``(n,)``."""
    return gmr_log_density(model.readout, np.asarray(positions) - model.ds.attractor, velocities)


def sprt_thresholds(alpha: float, beta: float) -> tuple[float, float]:
    """Wald's ``(upper, lower)`` thresholds for error rates ``alpha`` (false handover) and
    ``beta`` (missed handover), each in (0, 0.5)."""
    if not (0.0 < alpha < 0.5 and 0.0 < beta < 0.5):
        raise ValueError(f"alpha and beta must be in (0, 0.5), got {alpha}, {beta}")
    return float(np.log((1.0 - beta) / alpha)), float(np.log(beta / (1.0 - alpha)))


def integrated_autocorrelation_time(series, max_lag: int = 200) -> float:
    """``tau = 1 + 2 sum_k rho_k`` of stationary pieces, pooled, truncated at the first
    non-positive autocorrelation (Geyer's initial positive sequence, simplified).

    Parameters
    ----------
    series : sequence of ndarray, each (n_i,)
        Pieces of one process (e.g. the evidence of each trial while the hand moves); each is
        centred on its own mean.
    """
    pieces = [np.asarray(s, dtype=float) - np.mean(s) for s in series if len(s) > 2]
    if not pieces:
        return 1.0
    variance = sum((p * p).sum() for p in pieces) / sum(p.size for p in pieces)
    if variance <= 0.0:
        return 1.0
    tau = 1.0
    for lag in range(1, max_lag):
        pairs = [(p[:-lag] * p[lag:]).sum() for p in pieces if p.size > lag]
        count = sum(p.size - lag for p in pieces if p.size > lag)
        if count == 0:
            break
        rho = sum(pairs) / count / variance
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return float(tau)


@dataclass(frozen=True, eq=False)
class RecognizerConfig:
    """Calibrated recognizer settings (see the module docstring).

    Attributes
    ----------
    evidence_scale : float
        ``1 / tau`` (dimensionless, in (0, 1]).
    clip : float
        Largest magnitude of one sample's raw evidence (nats).
    upper, lower : float
        SPRT thresholds on ``S`` (nats); ``lower < 0 < upper``.
    moving_speed : float
        Speed (m/s) above which the hand counts as moving and evidence accumulates.
    """

    evidence_scale: float
    clip: float
    upper: float
    lower: float
    moving_speed: float

    def __post_init__(self):
        if not 0.0 < self.evidence_scale <= 1.0:
            raise ValueError(f"evidence_scale must be in (0, 1], got {self.evidence_scale}")
        if not (self.clip > 0 and self.lower < 0.0 < self.upper and self.moving_speed > 0):
            raise ValueError("need clip > 0, lower < 0 < upper and moving_speed > 0")


@dataclass(frozen=True, eq=False)
class RecognizerState:
    """``llr`` = ``S`` (nats), the current decision, and how many samples gave evidence."""

    llr: float = 0.0
    decision: str = "undecided"
    n_evidence: int = 0


def recognizer_initial_state() -> RecognizerState:
    return RecognizerState()


def recognizer_step(config: RecognizerConfig, state: RecognizerState, log_lik_handover: float,
                    log_lik_place: float, moving: bool, truncate: bool = False
                    ) -> tuple[RecognizerState, float]:
    """Add one sample's evidence; returns the new state and the increment added to ``S``.

    The increment is ``evidence_scale * clip(l_h - l_p)`` while ``moving`` and 0 otherwise,
    less whatever would take ``S`` beyond ``[lower, upper]``.
    Non-finite likelihoods (e.g. both underflowing far from every demonstration) add nothing.
    ``truncate`` (the caller's signal that the movement has ended) turns an ``undecided`` state
    into ``place``: a truncated test that is deliberately one-sided, because a robot reaching out
    for a placement is worse than one that waits: only evidence crossing ``upper`` engages it.
    """
    raw = log_lik_handover - log_lik_place
    if truncate and state.decision == "undecided":
        return RecognizerState(state.llr, "place", state.n_evidence), 0.0
    if not moving or not np.isfinite(raw):
        return state, 0.0
    step = config.evidence_scale * float(np.clip(raw, -config.clip, config.clip))
    llr = min(max(state.llr + step, config.lower), config.upper)
    increment = llr - state.llr
    decision = state.decision
    if llr >= config.upper:
        decision = "handover"
    elif llr <= config.lower:
        decision = "place"
    return RecognizerState(llr, decision, state.n_evidence + 1), increment

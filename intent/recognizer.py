"""Handover-vs-place recognition: a calibrated sequential log-likelihood ratio (Wald's SPRT).

Each leader action has a SEDS model; its joint GMM over ``[x - x*, xdot]`` read out by GMR gives
the per-sample likelihood of the filtered velocity given the filtered position, in the frame of
that action's own attractor,

    l_a(x, v) = log p_a(v | x' - x*_a) = log sum_k h_k(x') N(v | A_k (x' - x*_a), c_a E_k),

with ``c_a`` a covariance inflation calibrated on held-out trials (see :mod:`intent.training`).
The position is read in the *onset frame* ``x' = x - (1 - w) (o - o_ref)``, with ``o`` where
this movement began (the gate's origin), ``o_ref`` the mean origin of the training movements and
``w = min(|x - o| / r_a, 1)`` the part of the action's mean reach ``r_a`` travelled so far: at the
start the hand is judged relative to where it began (a partner who sits 10 cm further right than
any training partner starts where the models expect a movement to start), and by the end of a
reach in the world frame, where the goals are (the handover point between the partners, the
place on the table). (A model without ``o_ref`` reads world positions, ``x' = x``.)
The evidence of one sample is the clipped difference ``d = clip(l_h - l_p, -clip, clip)``,
calibrated by the part of the reach travelled, ``w_h = min(|x - o| / r_h, 1)`` (``r_h`` the
handover reach): in the bin ``j`` of ``w_h`` it counts ``g_j (d + b_j)``. It is accumulated
only while the hand moves, after multiplication by ``evidence_scale``:

    S_n = S_{n-1} + evidence_scale * g_j(n) * (d_n + b_j(n)).

Gain and offset are the logistic-regression calibration of a likelihood ratio (as in forensic
speaker recognition, Brummer & du Preez 2006), fitted per bin on held-out trials, classes and
trials weighted equally: ``P(handover | d, j) = sigmoid(a_j (d + b_j))``, ``g_j = a_j / max_i
a_i`` (0 where ``a_j <= 0``). Two models that are both wrong for a new partner give ratios that
are biased, e.g. strongly positive on handovers but only weakly negative on placements: the
offset centres the evidence where the held-out actions separate. And the first part of a reach
tells the actions apart far less than the rest (held out on the shipped dataset, the first 20 %
of the handover reach: AUC 0.44-0.61 per sample; from there on 0.90-0.97): the gain lets each
part of the reach count as much as it tells.

Successive 120 Hz samples are strongly correlated, so the sum of per-sample terms is
overconfident by about the integrated autocorrelation time ``tau`` of the calibrated evidence
``e`` (the variance of a sum of ``n`` correlated terms is ``n tau var(e)`` instead of ``n
var(e)``); ``evidence_scale = 1 / tau``, measured on held-out training trials, turns ``S`` back
into an honest log-likelihood ratio. Wald's thresholds for a target rate ``alpha`` of
placements taken for handovers and ``beta`` of handovers taken for placements are ``upper =
log((1 - beta) / alpha)`` and ``lower = log(beta / (1 - alpha))``; the decision moves to
``handover`` when ``S >= upper`` and to ``place`` when ``S <= lower``. ``S`` is kept within
``[lower, upper]`` (reflecting boundaries, as in Page's CUSUM): evidence beyond a threshold adds
nothing, so reversing a decision always takes exactly the evidence of the gap between the
thresholds (the hysteresis), however long the hand moved before. Because ``place`` is
provisional (only ``handover`` moves the robot, and a placement's decision can still turn into
one), ``lower`` is also the floor of ``S``: training may choose one shallower than Wald's (see
:func:`intent.training.choose_stopping_rule`), so that a placement is declared sooner and a
handover whose first samples looked like a placement has less to climb back. And a handover
is decided only once the hand has travelled ``handover_min_phase`` of the handover reach
(``w_h >= handover_min_phase``; 0 in a model without it): before that, ``S`` may reach
``upper`` but the decision waits (held out on the shipped dataset, the placements taken for
handovers crossed ``upper`` at 26-30 % of the reach, the handovers mostly after 30 %).

A *forced* decision (what the recognizer answers when asked before it has decided, as the
evaluation asks at 10 %, ..., 100 % of the motion) is read from the state by
:func:`forced_decision`, in one of ``FORCED_READOUTS``: ``decision``, the decision if one was
reached (a provisional ``place`` included), else the sign of ``S``; ``bounded``, ``handover``
if one was decided, else the sign of ``S`` (a provisional ``place`` and the wait before a
handover ignored); ``unbounded``, ``handover`` if one was decided, else the sign of the same
scaled evidence summed without the bounds ``[lower, upper]`` (``L_n = L_{n-1} +
evidence_scale * g_j(n) * (d_n + b_j(n))``, the calibrated log-likelihood ratio, whose sign
is the Bayes decision for equal priors; the floor that lets a handover recover quickly also
forgets a placement's negative evidence). Training chooses the readout (see
:func:`intent.training.choose_forced_readout`); it changes nothing the robot does.

Over a session with one partner, a model with a ``partner_prior`` counts ``e - c_j`` instead of
a sample's calibrated evidence ``e`` in bin ``j``: ``c_j`` recentres the evidence where this
partner's actions separate, learnt from the partner's completed movements (:mod:`intent.partner`).
The state keeps the current movement's calibrated evidence per bin for that.

Reference: A. Wald, "Sequential tests of statistical hypotheses", Ann. Math. Statist. 16(2),
1945.
"""

from __future__ import annotations

import dataclasses
from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

from dynamics._checks import finite_number, finite_point
from dynamics.gmr import GMRConditioner, gmr_conditioner, gmr_log_density, gmr_log_density_one
from dynamics.seds import SEDSParams

from .gate import MAX_MOVING_SPEED_M_S

__all__ = [
    "DECISIONS",
    "FORCED_READOUTS",
    "LeaderModel",
    "RecognizerConfig",
    "RecognizerState",
    "leader_log_likelihood",
    "onset_frame",
    "travelled_fraction",
    "calibrated_evidence",
    "calibrated_evidence_one",
    "phase_bin",
    "leader_log_likelihood_batch",
    "sprt_thresholds",
    "integrated_autocorrelation_time",
    "recognizer_initial_state",
    "recognizer_step",
    "forced_decision",
]

DECISIONS = ("undecided", "handover", "place")
#: How :func:`forced_decision` reads a state (the first: the readout of models before it).
FORCED_READOUTS = ("decision", "bounded", "unbounded")
#: Bounds of the settings a model may carry: thresholds, clip (nats), reach (m), speed (m/s)
#: and covariance inflation (training tries up to 64).
MAX_EVIDENCE_NATS = 100.0
MAX_REACH_M = 5.0
MAX_INFLATION = 1e3
#: Largest prior weight (movements) of the adaptation to a partner (training tries up to 8).
MAX_PARTNER_PRIOR = 1e3


@dataclass(frozen=True, eq=False)
class LeaderModel:
    """One leader action: its DS and the likelihood readout built from it.

    Attributes
    ----------
    ds : SEDSParams
        The action's DS (onset frame, or world frame without ``onset_reference``; attractor =
        the mean of the action's end points read in that frame).
    covariance_inflation : float
        ``c_a`` multiplying every velocity covariance ``E_k`` of the joint GMM (>= 1 after
        calibration; 1 = the training residuals).
    onset_reference : ndarray (3,) or None
        ``o_ref`` (m, world): where the training movements began on average; None reads
        positions in the world frame.
    reach_m : float
        ``r_a`` (m): the action's mean distance from origin to end point, over which the onset
        frame blends into the world frame (onset-frame models only).
    readout : GMRConditioner
        Derived: ``p(v | x' - x*)`` of the inflated joint GMM.
    """

    ds: SEDSParams
    covariance_inflation: float = 1.0
    onset_reference: np.ndarray | None = None
    reach_m: float = float("nan")
    readout: GMRConditioner = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "covariance_inflation", finite_number(
            "covariance_inflation", self.covariance_inflation, 0.0, MAX_INFLATION,
            low_open=True))
        if self.onset_reference is not None:
            object.__setattr__(self, "onset_reference", finite_point(
                "onset_reference", self.onset_reference, self.ds.n_dims))
            object.__setattr__(self, "reach_m", finite_number("reach_m", self.reach_m, 0.0,
                                                              MAX_REACH_M, low_open=True))
        inflated = SEDSParams(self.ds.priors, self.ds.means, self.ds.covariances, self.ds.A,
                              self.covariance_inflation * self.ds.velocity_covariances,
                              self.ds.attractor)
        n = self.ds.n_dims
        object.__setattr__(self, "readout", gmr_conditioner(
            inflated.joint_gmm(), list(range(n)), list(range(n, 2 * n))))


def _offset(model: LeaderModel, positions, origin) -> np.ndarray:
    """``x' - x*``: positions ``(..., 3)`` (m, world) in the readout's frame."""
    positions = np.asarray(positions, dtype=float)
    if model.onset_reference is None:
        return positions - model.ds.attractor
    if origin is None:
        raise ValueError("an onset-frame leader model needs the movement's origin")
    return onset_frame(positions, origin, model.onset_reference, model.reach_m) - model.ds.attractor


def travelled_fraction(positions, origin, reach_m: float) -> np.ndarray:
    """``w = min(|x - o| / r, 1)``: the part of a reach of length ``reach_m`` travelled by
    positions ``(..., 3)`` of a movement that began at ``origin (3,)`` (all m); shape ``(...)``."""
    travelled = np.linalg.norm(np.asarray(positions, dtype=float) - np.asarray(origin, float),
                               axis=-1)
    return np.minimum(travelled / reach_m, 1.0)


def onset_frame(positions, origin, onset_reference, reach_m: float) -> np.ndarray:
    """``x' = x - (1 - w) (o - o_ref)`` with ``w`` the :func:`travelled_fraction` of a reach of
    ``reach_m``: positions ``(..., 3)`` of a movement that began at ``origin (3,)``, all m (see
    the module docstring)."""
    positions = np.asarray(positions, dtype=float)
    shift = np.asarray(origin, dtype=float) - onset_reference
    w = travelled_fraction(positions, origin, reach_m)
    return positions - (1.0 - w)[..., None] * shift


def leader_log_likelihood(model: LeaderModel, position, velocity, origin=None) -> float:
    """``log p_a(v | x')`` for one sample: position (m, world), velocity (m/s) and the movement's
    origin (m, world; needed by an onset-frame model), each ``(3,)``."""
    return gmr_log_density_one(model.readout, _offset(model, position, origin), velocity)


def leader_log_likelihood_batch(model: LeaderModel, positions, velocities,
                                origin=None) -> np.ndarray:
    """:func:`leader_log_likelihood` for rows ``(n, 3)`` of one movement; returns ``(n,)``."""
    return gmr_log_density(model.readout, _offset(model, positions, origin), velocities)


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
    phase_reach_m : float
        ``r_h`` (m): the reach whose travelled part ``w_h`` selects the calibration bin.
    phase_edges : tuple of float
        Bin edges of ``w_h``, increasing from 0 to at least 1 (bin ``j`` is ``[e_j, e_j+1)``).
    phase_gains, phase_offsets : tuple of float
        ``g_j`` in [0, 1] and ``b_j`` (nats, ``|b_j| < clip``) of each bin. The defaults, one
        bin with gain 1 and offset 0, give the uncalibrated evidence.
    handover_min_phase : float
        In [0, 1): the travelled part ``w_h`` of the handover reach before which ``S >=
        upper`` does not yet decide a handover (0: no such wait, as models before it).
    forced_readout : str
        One of ``FORCED_READOUTS``: how :func:`forced_decision` reads the state (``decision``
        in models before it).
    partner_prior : float or None
        ``N0`` (movements, in ``(0, MAX_PARTNER_PRIOR]``) of the adaptation to a partner over a
        session (:mod:`intent.partner`); None: no adaptation (models before it).
    """

    evidence_scale: float
    clip: float
    upper: float
    lower: float
    moving_speed: float
    phase_reach_m: float = 1.0
    phase_edges: tuple = (0.0, 1.0)
    phase_gains: tuple = (1.0,)
    phase_offsets: tuple = (0.0,)
    handover_min_phase: float = 0.0
    forced_readout: str = "decision"
    partner_prior: float | None = None

    def __post_init__(self):
        checks = {"evidence_scale": (0.0, 1.0), "clip": (0.0, MAX_EVIDENCE_NATS),
                  "upper": (0.0, MAX_EVIDENCE_NATS), "moving_speed": (0.0, MAX_MOVING_SPEED_M_S),
                  "phase_reach_m": (0.0, MAX_REACH_M)}
        for name, (low, high) in checks.items():
            object.__setattr__(self, name, finite_number(name, getattr(self, name), low, high,
                                                         low_open=True))
        object.__setattr__(self, "lower", finite_number("lower", self.lower, -MAX_EVIDENCE_NATS,
                                                        0.0, high_open=True))
        object.__setattr__(self, "handover_min_phase", finite_number(
            "handover_min_phase", self.handover_min_phase, 0.0, 1.0, high_open=True))
        if self.partner_prior is not None:
            object.__setattr__(self, "partner_prior", finite_number(
                "partner_prior", self.partner_prior, 0.0, MAX_PARTNER_PRIOR, low_open=True))
        if self.forced_readout not in FORCED_READOUTS:
            raise ValueError(f"forced_readout must be one of {FORCED_READOUTS}, got "
                             f"{self.forced_readout!r}")
        for name in ("phase_edges", "phase_gains", "phase_offsets"):
            values = getattr(self, name)
            if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
                raise ValueError(f"{name} must be a sequence of numbers, got {values!r}")
            object.__setattr__(self, name, tuple(
                finite_number(f"{name}[{i}]", v) for i, v in enumerate(values)))
        edges, gains, offsets = self.phase_edges, self.phase_gains, self.phase_offsets
        if not (len(edges) >= 2 and edges[0] == 0.0 and edges[-1] >= 1.0
                and all(np.diff(edges) > 0.0)):
            raise ValueError(f"phase_edges must increase from 0 to >= 1, got {edges}")
        if not len(gains) == len(offsets) == len(edges) - 1:
            raise ValueError(f"need one gain and one offset per phase bin ({len(edges) - 1}), "
                             f"got {len(gains)} and {len(offsets)}")
        if not all(0.0 <= g <= 1.0 for g in gains):
            raise ValueError(f"phase gains must be in [0, 1], got {gains}")
        if not all(abs(b) < self.clip for b in offsets):
            raise ValueError(f"need |phase offset| < clip, got {offsets}")


def calibrated_evidence(config: RecognizerConfig, raw, phase):
    """``g_j (clip(raw) + b_j)`` for raw evidence ``l_h - l_p`` (nats) at travelled part
    ``phase`` of the handover reach (``w_h`` in [0, 1]), NaN in bins of gain 0 (no evidence);
    scalars or arrays of one shape."""
    edges = np.asarray(config.phase_edges)
    j = np.clip(np.searchsorted(edges, phase, side="right") - 1, 0, edges.size - 2)
    gains, offsets = np.asarray(config.phase_gains)[j], np.asarray(config.phase_offsets)[j]
    evidence = gains * (np.clip(raw, -config.clip, config.clip) + offsets)
    return np.where(gains > 0.0, evidence, np.nan)


def phase_bin(config: RecognizerConfig, phase: float) -> int:
    """The calibration bin ``j`` of a travelled part ``phase`` of the handover reach (the last
    bin takes everything beyond it)."""
    return min(max(bisect_right(config.phase_edges, phase) - 1, 0), len(config.phase_gains) - 1)


def calibrated_evidence_one(config: RecognizerConfig, raw: float, phase: float) -> float:
    """Single-sample :func:`calibrated_evidence` (plain floats: the live loop's path)."""
    j = phase_bin(config, phase)
    gain = config.phase_gains[j]
    if gain <= 0.0:
        return float("nan")
    return gain * (min(max(raw, -config.clip), config.clip) + config.phase_offsets[j])


@dataclass(frozen=True, eq=False)
class RecognizerState:
    """``llr`` = ``S`` (nats), the current decision, how many samples gave evidence, ``total``
    = ``L`` (nats): the same scaled evidence summed without the bounds ``[lower, upper]``; and,
    for the adaptation to a partner, the movement's calibrated evidence (before any shift and
    the scale) summed per bin and counted (``bin_sums``, ``bin_counts``: empty before the first
    sample) and whether the movement was counted into the partner's statistics."""

    llr: float = 0.0
    decision: str = "undecided"
    n_evidence: int = 0
    total: float = 0.0
    bin_sums: tuple = ()
    bin_counts: tuple = ()
    partner_counted: bool = False

    def bin_means(self) -> tuple:
        """The movement's mean calibrated evidence per bin (nats; NaN where it gave none)."""
        return tuple(s / n if n else float("nan")
                     for s, n in zip(self.bin_sums, self.bin_counts, strict=True))


def recognizer_initial_state() -> RecognizerState:
    return RecognizerState()


def recognizer_step(config: RecognizerConfig, state: RecognizerState, log_lik_handover: float,
                    log_lik_place: float, moving: bool, phase: float, truncate: bool = False,
                    shifts: tuple = ()) -> tuple[RecognizerState, float]:
    """Add one sample's evidence; returns the new state and the increment added to ``S``.

    The increment is ``evidence_scale`` times the :func:`calibrated_evidence` of ``l_h - l_p``
    at ``phase`` (the travelled part ``w_h`` of the handover reach), less the partner's shift
    of its bin (``shifts``, one per bin, nats; empty: none), while ``moving`` and 0
    otherwise, less whatever would take ``S`` beyond ``[lower, upper]``. Non-finite likelihoods
    (e.g. both underflowing far from every demonstration) and bins of gain 0 add nothing.
    ``S`` reaching ``upper`` decides ``handover`` only from ``phase >= handover_min_phase`` on.
    ``truncate`` (the caller's signal that the movement has ended) turns an ``undecided`` state
    into ``place``: a truncated test that is deliberately one-sided, because a robot reaching out
    for a placement is worse than one that waits: only evidence crossing ``upper`` engages it.
    """
    raw = log_lik_handover - log_lik_place
    if truncate and state.decision == "undecided":
        return dataclasses.replace(state, decision="place"), 0.0
    if not moving or not np.isfinite(raw):
        return state, 0.0
    evidence = calibrated_evidence_one(config, float(raw), float(phase))
    if not np.isfinite(evidence):
        return state, 0.0
    j = phase_bin(config, float(phase))
    sums = list(state.bin_sums) or [0.0] * len(config.phase_gains)
    counts = list(state.bin_counts) or [0] * len(config.phase_gains)
    sums[j] += evidence
    counts[j] += 1
    step = config.evidence_scale * (evidence - shifts[j] if shifts else evidence)
    llr = min(max(state.llr + step, config.lower), config.upper)
    increment = llr - state.llr
    decision = state.decision
    if llr >= config.upper and phase >= config.handover_min_phase:
        decision = "handover"
    elif llr <= config.lower:
        decision = "place"
    return RecognizerState(llr, decision, state.n_evidence + 1, state.total + step, tuple(sums),
                           tuple(counts), state.partner_counted), increment


def forced_decision(state: RecognizerState, readout: str = "decision") -> str:
    """``handover`` or ``place``: the answer of a recognizer in ``state`` forced to decide now,
    read as ``readout`` (one of ``FORCED_READOUTS``, see the module docstring). No evidence
    (``S = L = 0``) reads as ``place``."""
    if readout not in FORCED_READOUTS:
        raise ValueError(f"readout must be one of {FORCED_READOUTS}, got {readout!r}")
    if state.decision == "handover" or (readout == "decision" and state.decision == "place"):
        return state.decision
    evidence = state.total if readout == "unbounded" else state.llr
    return "handover" if evidence > 0.0 else "place"

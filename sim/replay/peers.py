"""Recognition peers: other ways to tell a handover from a placement, on the same front end.

Every peer sees what ours sees: the leader's wrist through the causal Kalman filter of the model
under test (the noise model fitted to the training tracks), the movement beginning where the
gate sees it begin (the first filtered sample faster than the model's moving speed, ``onset``
below; its position is the movement's *origin*). Peers are trained on the same training trials
as ours and tuned on them only. Each peer answers two questions about a trial:

- ``forced(series, stop)``: its decision having seen the samples up to index ``stop``;
- ``decide(series)``: the decision it takes on its own, live, and the sample index at which it
  takes it (its own stopping rule).

**Interaction ProMPs** (:class:`ProMPRecognizer`; Maeda et al. 2017, the probabilistic-primitive
recogniser of HRI): one ProMP per action over the leader's wrist (``movement_primitives``,
DFKI: Gaussian basis functions over the phase, the weight distribution learned from the
training motions by its EM), the action whose ProMP gives the observed partial trajectory the
higher likelihood ``p(y_1:n | action) = N(Y; Phi(z) mu_w, Phi(z) Sigma_w Phi(z)^T + sigma^2 I)``.
The phase is estimated as Maeda et al. do: every training demonstration of an action gives a
candidate speed (its duration ``T_j``, phase ``z = (t - t_onset) / T_j``), and the observation's
likelihood is that of the most likely candidate (MAP phase). Its stopping rule, which the paper
does not have (its robot observes a fixed part of the motion), is a pair of thresholds on the
log-likelihood ratio, chosen on held-out training subjects like ours (see
:func:`choose_thresholds`). Its settings (frame, basis functions, observation noise) are
chosen twice on those subjects, as ours chooses its forced readout apart from its stopping
rule: for the best harmonic mean of its own decisions, and for the best forced accuracy
(:func:`forced_accuracy`); :class:`TwoReadouts` answers each question with its own.

**TEASER** (:class:`TEASERRecognizer`; Schäfer and Leser 2020, via ``aeon``): a classifier per
prefix length, a one-class SVM per prefix that accepts a prediction as safe, and a decision
once ``v`` consecutive prefixes agree and are safe (``v`` tuned by TEASER itself on the training
data, for the best harmonic mean of accuracy and earliness). The series start at the onset on a
uniform grid, the same length for every trial (a hand that has arrived holds still).

The recognisers' settings are chosen by subject-wise inner folds of the training trials (never
the held-out trials) in :func:`fit_peers`.

References: G. Maeda, G. Neumann, M. Ewerton, R. Lioutikov, O. Kroemer, J. Peters,
"Probabilistic movement primitives for coordination of multiple human-robot collaborative
tasks", Autonomous Robots 41, 2017. P. Schäfer, U. Leser, "TEASER: early and accurate time
series classification", Data Mining and Knowledge Discovery 34, 2020.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dynamics.errors import NotFittedError

if TYPE_CHECKING:
    from intent.kalman import KalmanConfig

__all__ = ["LeaderSeries", "leader_series", "ProMPRecognizer", "TEASERRecognizer",
           "PeerOptions", "choose_thresholds", "threshold_decision", "observed_fraction",
           "demonstrations", "fit_peers", "forced_accuracy", "TwoReadouts", "PEERS",
           "peer_dependencies_missing"]

#: The peers, in the order they are reported, and the package each needs.
PEERS = {"promp": "movement_primitives", "teaser": "aeon"}
#: Candidate magnitudes (nats) of the ProMP's decision thresholds.
THRESHOLDS = (0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0,
              1000.0, 2000.0, 5000.0)


def peer_dependencies_missing() -> dict[str, str]:
    """``{peer: package}`` of the peers whose package is not installed."""
    from importlib.util import find_spec

    return {peer: package for peer, package in PEERS.items() if find_spec(package) is None}


@dataclass(frozen=True, eq=False)
class LeaderSeries:
    """One trial's leader as the peers see it.

    Attributes
    ----------
    t : ndarray (n,)
        Sample times (s), the trial's clock.
    positions : ndarray (n, 3)
        Causally filtered positions (m, world; NaN before the filter starts).
    onset : int or None
        First sample faster than the moving speed (None: the hand never moves).
    """

    t: np.ndarray
    positions: np.ndarray
    onset: int | None

    @property
    def origin(self) -> np.ndarray:
        """Where the movement began (m): the position at the onset."""
        return self.positions[self.onset]

    def grid(self, rate_hz: float, start_s: float, n_points: int) -> np.ndarray:
        """Positions ``(n_points, 3)`` at ``t_onset + start_s + k / rate_hz`` (linear
        interpolation; before the first and after the last sample, the nearest one)."""
        times = self.t[self.onset] + start_s + np.arange(n_points) / rate_hz
        ok = np.all(np.isfinite(self.positions), axis=1)
        return np.column_stack([np.interp(times, self.t[ok], self.positions[ok, axis])
                                for axis in range(3)])


def leader_series(kalman: KalmanConfig, moving_speed: float, t, leader) -> LeaderSeries:
    """The peers' front end for one trial: the causal filter over ``leader (n, 3)`` (m) at
    ``t (n,)`` (s), and the onset at ``moving_speed`` (m/s)."""
    from intent.kalman import filter_track

    track = filter_track(kalman, t, leader)
    speeds = np.nan_to_num(np.linalg.norm(track.velocities, axis=1))
    moving = np.flatnonzero(speeds > moving_speed)
    return LeaderSeries(np.asarray(t, dtype=float), track.positions,
                        int(moving[0]) if moving.size else None)


def _frame(series: LeaderSeries, positions: np.ndarray, frame: str) -> np.ndarray:
    return positions - series.origin if frame == "origin" else positions


def _check_fitted(estimator, attribute: str) -> None:
    if not hasattr(estimator, attribute):
        raise NotFittedError(estimator)


def threshold_decision(scores: np.ndarray, upper: float, lower: float) -> tuple[str, int]:
    """The one-shot decision on a sequence of log-likelihood ratios ``scores (n,)`` (nats,
    handover positive): ``handover`` at the first score ``>= upper``, ``place`` at the first
    ``<= lower``, whichever comes first; without either, ``place`` at the last index (as ours:
    a movement that ends undecided is a placement, the robot waits). Returns the decision and
    its index."""
    crossed = np.flatnonzero((scores >= upper) | (scores <= lower))
    if not crossed.size:
        return "place", scores.size - 1
    k = int(crossed[0])
    return ("handover" if scores[k] >= upper else "place"), k


def choose_thresholds(sequences, alpha: float) -> tuple[float, float, float]:
    """Thresholds ``(upper, lower)`` of :func:`threshold_decision` and the harmonic mean they
    reach, from held-out score sequences ``[(label, scores (n,), fractions (n,))]``
    (``fractions``: the part of the motion observed at each score).

    Among the pairs of :data:`THRESHOLDS` (``upper = +T1``, ``lower = -T2``) whose rate of
    placements taken for handovers is at most ``alpha``, the one with the highest harmonic
    mean of accuracy and earliness (ties: the later, safer pair); the pair with the fewest
    placements taken for handovers when none is.
    """
    from intent.training import harmonic_mean  # scikit-learn: not at import (resonance --help)

    best = None
    for upper in THRESHOLDS:
        for lower in THRESHOLDS:
            correct, false, places, seen = 0, 0, 0, []
            for label, scores, fractions in sequences:
                decision, k = threshold_decision(scores, upper, -lower)
                correct += decision == label
                places += label == "place"
                false += label == "place" and decision == "handover"
                seen.append(fractions[k])
            accuracy = correct / len(sequences)
            rate = false / places if places else 0.0
            hm = harmonic_mean(accuracy, float(np.mean(np.clip(seen, 0, 1))))
            key = (1, hm, upper + lower) if rate <= alpha else (0, -rate, hm, upper + lower)
            if best is None or key > best[0]:
                best = (key, upper, -lower, hm)
    return best[1], best[2], best[3]


def forced_accuracy(sequences) -> float:
    """Mean forced accuracy over :data:`sim.replay.evaluation.FRACTIONS` of held-out score
    sequences ``[(label, scores (n,), fractions (n,))]``: at each fraction, the sign of the
    last score computed by then (``place`` before any, and on a tie, as
    :meth:`ProMPRecognizer.forced`)."""
    from sim.replay.evaluation import FRACTIONS

    right = 0
    for label, scores, fractions in sequences:
        seen = np.searchsorted(fractions, np.asarray(FRACTIONS) + 1e-9)
        last = np.where(seen > 0, scores[np.maximum(seen - 1, 0)], 0.0)
        right += int(np.sum(np.where(last > 0.0, "handover", "place") == label))
    return right / (len(sequences) * len(FRACTIONS))


def _observe(y: np.ndarray, predicted: np.ndarray, HS: np.ndarray, S: np.ndarray,
             mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Condition a batch of Gaussian states on one observation ``y = H x + noise``, in place.

    Parameters
    ----------
    y : ndarray (3,)
        The observation (m).
    predicted, HS, S : ndarray (..., 3), (..., 3, D), (..., 3, 3)
        ``H mean``, ``H cov`` and ``H cov H^T + sigma^2 I_3`` of each state.
    mean, cov : ndarray (..., D), (..., D, D)
        The states, updated: ``mean += W^T z``, ``cov -= W^T W`` with ``S = L L^T``, ``z = L^-1
        (y - H mean)`` and ``W = L^-1 H cov`` (the Kalman update, symmetric by construction).

    Returns
    -------
    ndarray (...)
        ``log N(y; H mean, S)`` (nats) before the update.
    """
    L = np.linalg.cholesky(S)
    z = np.linalg.solve(L, (y - predicted)[..., None])                       # (..., 3, 1)
    W = np.linalg.solve(L, HS)                                               # (..., 3, D)
    Wt = W.swapaxes(-1, -2)
    mean += (Wt @ z)[..., 0]
    cov -= Wt @ W
    return -0.5 * (np.sum(z[..., 0] ** 2, axis=-1) + 3 * np.log(2.0 * np.pi)) - np.sum(
        np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)


def _saturation(Phi: np.ndarray) -> np.ndarray:
    """``(n_candidates,)``: the first observation of each candidate from which its basis row
    no longer changes (its phase held at 1), ``n`` if it changes to the end."""
    same = np.all(Phi == Phi[:, -1:, :], axis=2)                             # (a, n)
    constant_tail = np.cumprod(same[:, ::-1], axis=1).sum(axis=1)
    return Phi.shape[1] - constant_tail


def _promp_log_likelihood(Phi: np.ndarray, Y: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                          variances: np.ndarray, lengths=None) -> np.ndarray:
    """``log N(vec Y_1:m; A mu_w, A Sigma_w A^T + sigma^2 I)`` for each noise level, prefix
    length ``m`` and candidate phasing.

    Parameters
    ----------
    Phi : ndarray (n_candidates, n, B)
        The basis at each observation's phase, per candidate; ``A = I_3 (x) Phi``.
    Y : ndarray (n, 3)
        Observed positions (m).
    mean : ndarray (3, B)
        Weight mean, one row per dimension.
    cov : ndarray (3B, 3B)
        Weight covariance ``Sigma_w`` (dimension-major).
    variances : ndarray (n_noises,)
        Observation noise levels ``sigma^2`` (m^2).
    lengths : sequence of int, optional
        Prefix lengths ``m`` in ``[1, n]`` (default: ``[n]``).

    Returns
    -------
    ndarray (n_noises, n_prefixes, n_candidates)
        Log-likelihoods (nats), by the chain rule ``log p(y_1:m) = sum_i log p(y_i | y_1:i-1)``
        in two parts. Up to ``k``, the first observation from which no candidate's basis row
        changes any more (every phase held at 1: the rest of the trial after the motion), the
        observations' joint Gaussian, ordered by time: the Cholesky factor of its covariance
        gives every prefix at once (the leading ``3m`` rows of ``L^-1 (y - A mu)`` and of
        ``diag L``). From ``k`` on, the observations see the weights only through ``x = H_k
        w`` (``H_k = I_3 (x) phi_k``): ``x``'s 3-D Gaussian given the first ``k`` is
        conditioned on one observation at a time (a Kalman update, :func:`_observe`), each
        observation's predictive density summed. The same densities as conditioning the
        ``3B``-D weights on each observation in turn (the ProMP conditioning of Paraschos et
        al.), for a few batched factorisations instead of ``n`` updates of ``3B x 3B``
        covariances.
    """
    n_candidates, n, B = Phi.shape
    var = np.asarray(variances, dtype=float)
    requested = np.asarray([n] if lengths is None else lengths, dtype=int)
    k = int(_saturation(Phi).max())
    sigma_w = cov.reshape(3, B, 3, B)
    phi_k = Phi[:, k, :]                                                    # (a, B)
    x_mean = np.broadcast_to(np.einsum("ab,db->ad", phi_k, mean),
                             (var.size, n_candidates, 3)).copy()
    x_cov = np.broadcast_to(np.einsum("ab,dbec,ac->ade", phi_k, sigma_w, phi_k),
                            (var.size, n_candidates, 3, 3)).copy()
    steps = np.zeros((var.size, n_candidates, n))        # log p(y_i | y_1:i-1), nats
    if k:
        P = Phi[:, :k, :]
        PS = np.einsum("aib,dbec->aidec", P, sigma_w)                       # (a, k, 3, 3, B)
        C = np.einsum("aidec,ajc->aidje", PS, P).reshape(n_candidates, 3 * k, 3 * k)
        C = C + var[:, None, None, None] * np.eye(3 * k)                    # (s, a, 3k, 3k)
        residual = (Y[:k] - np.einsum("aib,db->aid", P, mean)).reshape(n_candidates, 3 * k)
        cross = np.einsum("aidec,ac->aide", PS, phi_k).reshape(n_candidates, 3 * k, 3)
        L = np.linalg.cholesky(C)
        solved = np.linalg.solve(L, np.broadcast_to(
            np.concatenate([residual[..., None], cross], axis=-1), C.shape[:-1] + (4,)))
        z, V = solved[..., 0], solved[..., 1:]                              # L^-1 r, L^-1 C_yx
        per_row = -0.5 * (z * z + np.log(2.0 * np.pi)) - np.log(
            np.diagonal(L, axis1=-2, axis2=-1))
        steps[..., :k] = per_row.reshape(var.size, n_candidates, k, 3).sum(axis=-1)
        x_mean += np.einsum("sajd,saj->sad", V, z)
        x_cov -= V.swapaxes(-1, -2) @ V
    noise = var[:, None, None, None] * np.eye(3)
    for i in range(k, n):
        steps[..., i] = _observe(Y[i], x_mean, x_cov, x_cov + noise, x_mean, x_cov)
    totals = np.cumsum(steps, axis=-1)                                      # (s, a, n)
    return totals[..., requested - 1].swapaxes(-1, -2)


class ProMPRecognizer:
    """Interaction ProMPs, one per action, over the leader's wrist (see the module docstring).

    Parameters
    ----------
    n_weights_per_dim : int
        Basis functions per dimension.
    frame : {"origin", "world"}
        Positions relative to the movement's origin, or world positions.
    noise_m : float
        Standard deviation (m) of the observation noise ``sigma`` of the likelihood. The EM's
        own estimate is the residual of the training demonstrations about their own weights
        (about 0.1 mm here), under which any new partner's path is grossly improbable, so it
        is a setting chosen on held-out training subjects (Maeda et al. set it by hand).
    rate_hz : float
        Observations (and the demonstrations) are taken on this grid from the onset.
    upper, lower : float
        The stopping rule's thresholds on the log-likelihood ratio (nats,
        :func:`threshold_decision`), chosen on held-out training subjects.
    """

    def __init__(self, n_weights_per_dim: int = 8, frame: str = "origin", noise_m: float = 0.02,
                 rate_hz: float = 20.0, upper: float = 10.0, lower: float = -10.0):
        self.n_weights_per_dim = n_weights_per_dim
        self.frame = frame
        self.noise_m = noise_m
        self.rate_hz = rate_hz
        self.upper = upper
        self.lower = lower

    def fit(self, series, labels, durations) -> ProMPRecognizer:
        """Learn one ProMP per action.

        Parameters
        ----------
        series : sequence of LeaderSeries
            Training trials (their onset must be known).
        labels : sequence of {"handover", "place"}
        durations : sequence of float
            Time (s) from each trial's onset to its arrival.
        """
        from movement_primitives.promp import ProMP

        self.params_ = {}
        for action in ("handover", "place"):
            Ts, Ys, lengths = [], [], []
            for s, label, duration in zip(series, labels, durations, strict=True):
                if label != action:
                    continue
                n = max(int(duration * self.rate_hz) + 1, 3)
                Ts.append(np.arange(n) / self.rate_hz)
                Ys.append(_frame(s, s.grid(self.rate_hz, 0.0, n), self.frame))
                lengths.append((n - 1) / self.rate_hz)
            promp = ProMP(3, self.n_weights_per_dim)
            promp.imitate(Ts, Ys)
            self.params_[action] = (promp.weight_mean.reshape(3, -1), promp.weight_cov,
                                    np.array(lengths))
        return self

    def _basis(self, phases: np.ndarray) -> np.ndarray:
        """``Phi (..., n_weights_per_dim)``: the ProMP's basis at ``phases`` in [0, 1], read
        through movement_primitives' own basis (one unit weight at a time)."""
        from movement_primitives.promp import ProMP

        one = ProMP(1, self.n_weights_per_dim)
        flat = np.append(phases.ravel(), 1.0)
        columns = [one.trajectory_from_weights(flat.copy(), np.eye(self.n_weights_per_dim)[j])
                   [:-1, 0] for j in range(self.n_weights_per_dim)]
        return np.stack(columns, axis=-1).reshape(*phases.shape, self.n_weights_per_dim)

    def _prefix_log_likelihoods(self, series: LeaderSeries, lengths, noises_m
                                ) -> dict[str, np.ndarray]:
        """``{action: (n_noises, n_prefixes)}``: the most likely candidate phasing's
        log-likelihood (nats) of the first ``lengths`` grid observations from the onset."""
        variances = np.square(np.atleast_1d(self.noise_m if noises_m is None else noises_m))
        n = int(max(lengths))
        Y = _frame(series, series.grid(self.rate_hz, 0.0, n), self.frame)
        elapsed = np.arange(n) / self.rate_hz
        result = {}
        for action, (mean, cov, durations) in self.params_.items():
            # One candidate phase per training demonstration: z = elapsed / T_j, held at 1
            # once the candidate motion is over.
            Phi = self._basis(np.minimum(elapsed[None, :] / np.maximum(durations[:, None],
                                                                       1e-9), 1.0))
            result[action] = np.max(_promp_log_likelihood(Phi, Y, mean, cov, variances,
                                                          lengths), axis=2)
        return result

    def _length(self, series: LeaderSeries, stop: int) -> int:
        """Grid observations from the onset complete at sample ``stop``."""
        return int((series.t[stop] - series.t[series.onset]) * self.rate_hz) + 1

    def log_likelihoods(self, series: LeaderSeries, stop: int, noises_m=None
                        ) -> dict[str, np.ndarray]:
        """``{action: max_j log p(Y | action, T_j)}`` (nats) of the grid observations from the
        onset up to the time of sample ``stop``, one per noise level of ``noises_m`` (m;
        default: ``(noise_m,)``); ``{}`` before the onset."""
        _check_fitted(self, "params_")
        if series.onset is None or stop < series.onset:
            return {}
        ll = self._prefix_log_likelihoods(series, [self._length(series, stop)], noises_m)
        return {action: values[:, 0] for action, values in ll.items()}

    def scores(self, series: LeaderSeries, noises_m=None) -> tuple[np.ndarray, np.ndarray]:
        """The log-likelihood ratios ``log p(Y | handover) - log p(Y | place)`` (nats; 0 before
        the onset) at every grid time from the onset to the trial's end, and the sample index
        each is computed at: ``(scores (m, n_noises), stops (m,))``."""
        _check_fitted(self, "params_")
        n_noises = np.atleast_1d(self.noise_m if noises_m is None else noises_m).size
        if series.onset is None:
            return np.zeros((1, n_noises)), np.array([series.t.size - 1])
        times = series.t[series.onset] + np.arange(
            self._length(series, series.t.size - 1)) / self.rate_hz
        stops = np.minimum(np.searchsorted(series.t, times + 1e-9) - 1, series.t.size - 1)
        stops = np.unique(np.maximum(stops, series.onset))
        ll = self._prefix_log_likelihoods(
            series, [self._length(series, k) for k in stops], noises_m)
        return (ll["handover"] - ll["place"]).T, stops

    def score(self, series: LeaderSeries, stop: int) -> float:
        """The log-likelihood ratio (nats) having seen up to sample ``stop``; 0 before the
        onset."""
        ll = self.log_likelihoods(series, stop)
        return float(ll["handover"][0] - ll["place"][0]) if ll else 0.0

    def forced(self, series: LeaderSeries, stop: int) -> str:
        """The action of higher likelihood having seen up to sample ``stop`` (``place`` on a
        tie, as ours)."""
        return "handover" if self.score(series, stop) > 0.0 else "place"

    def decide(self, series: LeaderSeries) -> tuple[str, int]:
        """The live decision (:func:`threshold_decision` on the scores) and its sample index."""
        scores, stops = self.scores(series)
        decision, k = threshold_decision(scores[:, 0], self.upper, self.lower)
        return decision, int(stops[k])


class TwoReadouts:
    """A peer whose own decisions come from one fitted recogniser and whose forced decisions
    from another, each tuned for its own figure (the same object when the tunings agree).

    Parameters
    ----------
    decider, forcer : recognisers with ``decide(series)`` and ``forced(series, stop)``
    """

    def __init__(self, decider, forcer):
        self.decider, self.forcer = decider, forcer

    def decide(self, series: LeaderSeries) -> tuple[str, int]:
        return self.decider.decide(series)

    def forced(self, series: LeaderSeries, stop: int) -> str:
        return self.forcer.forced(series, stop)


class TEASERRecognizer:
    """TEASER over the leader's wrist (see the module docstring), from ``aeon``.

    Parameters
    ----------
    rate_hz : float
        The series' sampling rate from the onset.
    n_points : int
        Prefix lengths at which TEASER has a classifier (TEASER's default: 20), evenly spaced
        from ``min_length`` samples to the full length.
    min_length : int
        The shortest prefix (MiniRocket needs 9 samples).
    n_kernels : int
        MiniRocket kernels of each prefix's classifier.
    random_state : int
    """

    def __init__(self, rate_hz: float = 60.0, n_points: int = 20, min_length: int = 9,
                 n_kernels: int = 2000, random_state: int = 0):
        self.rate_hz = rate_hz
        self.n_points = n_points
        self.min_length = min_length
        self.n_kernels = n_kernels
        self.random_state = random_state

    def _series(self, series: LeaderSeries) -> np.ndarray:
        """``(6, n_timepoints_)``: world positions and the displacement from the origin."""
        # The series begins min_length - 1 samples before the onset, so that the first prefix
        # is complete when the movement is detected.
        start = -(self.min_length - 1) / self.rate_hz
        world = series.grid(self.rate_hz, start, self.n_timepoints_)
        return np.vstack([world.T, (world - series.origin).T])

    def _time(self, series: LeaderSeries, length: int) -> float:
        """Time (s) at which a prefix of ``length`` samples is complete."""
        return series.t[series.onset] + (length - self.min_length) / self.rate_hz

    def fit(self, series, labels, durations) -> TEASERRecognizer:
        """Fit TEASER on the training trials (see :meth:`ProMPRecognizer.fit`)."""
        from aeon.classification.convolution_based import MiniRocketClassifier
        from aeon.classification.early_classification import TEASER
        from sklearn.linear_model import LogisticRegression

        self.n_timepoints_ = int(np.ceil(max(durations) * self.rate_hz)) + self.min_length
        points = np.unique(np.linspace(self.min_length, self.n_timepoints_, self.n_points)
                           .round().astype(int))
        self.classification_points_ = [int(p) for p in points]
        X = np.stack([self._series(s) for s in series])
        # Logistic regression, not MiniRocket's default ridge, so that TEASER's one-class SVMs
        # see probabilities (ridge gives 0/1 votes).
        estimator = MiniRocketClassifier(n_kernels=self.n_kernels,
                                         estimator=LogisticRegression(max_iter=1000),
                                         random_state=self.random_state)
        self.teaser_ = TEASER(estimator=estimator, classification_points=list(
            self.classification_points_), random_state=self.random_state)
        self.teaser_.fit(X, np.asarray(labels))
        return self

    def forced(self, series: LeaderSeries, stop: int) -> str:
        """The prediction of the longest prefix classifier complete at sample ``stop``
        (``place`` before the first)."""
        _check_fitted(self, "teaser_")
        if series.onset is None or stop < series.onset:
            return "place"
        length = int((series.t[stop] - series.t[series.onset]) * self.rate_hz) + self.min_length
        usable = [i for i, p in enumerate(self.classification_points_) if p <= length]
        if not usable:
            return "place"
        point = self.classification_points_[usable[-1]]
        X = self._series(series)[None, :, :point]
        return str(self.teaser_.estimators_[usable[-1]].predict(X)[0])

    def decide(self, series: LeaderSeries) -> tuple[str, int]:
        """TEASER's own decision and the sample index at which its prefix is complete."""
        _check_fitted(self, "teaser_")
        if series.onset is None:
            return "place", series.t.size - 1
        predictions, _ = self.teaser_.predict(self._series(series)[None])
        length = int(self.teaser_.state_info[0][3])
        k = int(np.searchsorted(series.t, self._time(series, length) - 1e-9))
        return str(predictions[0]), min(k, series.t.size - 1)


@dataclass(frozen=True)
class PeerOptions:
    """Settings of the peers and of their inner folds.

    Attributes
    ----------
    promp_weights : tuple of int
        Candidate basis functions per dimension of the ProMPs.
    promp_frames : tuple of str
        Candidate frames of the ProMPs' positions.
    promp_noises_m : tuple of float
        Candidate observation noise levels (m) of the ProMPs' likelihood.
    inner_folds : int
        Subject-wise inner folds of the training trials on which the ProMPs' settings and
        thresholds are chosen (capped by the number of training subjects).
    alpha : float
        The rate of placements taken for handovers the ProMPs' thresholds must keep on the
        inner folds (ours': training's ``alpha``).
    teaser_points, teaser_kernels, teaser_rate_hz : int, int, float
        TEASER's prefix classifiers, MiniRocket kernels and sampling rate.
    peers : tuple of str
        Which peers to run (of :data:`PEERS`).
    """

    promp_weights: tuple = (5, 8, 12, 16, 20, 24)
    promp_frames: tuple = ("origin", "world")
    promp_noises_m: tuple = (0.0003125, 0.000625, 0.00125, 0.0025, 0.005, 0.01, 0.02, 0.04)
    inner_folds: int = 3
    alpha: float = 0.01
    teaser_points: int = 20
    teaser_kernels: int = 2000
    teaser_rate_hz: float = 60.0
    peers: tuple = tuple(PEERS)


def observed_fraction(series: LeaderSeries, segment, stop) -> np.ndarray:
    """The part of the motion (``segment``: onset to arrival) elapsed at sample(s) ``stop``."""
    span = max(segment.arrival_t - segment.onset_t, 1e-9)
    return (series.t[stop] - segment.onset_t) / span


def _promp_sequences(series, labels, segments, subjects, folds, settings: dict, noises_m):
    """Held-out ``[(label, scores (m, n_noises), fractions (m,))]`` of ProMPs with
    ``settings`` over inner ``folds`` (tuples of subjects), one score column per noise level."""
    sequences = []
    for held_out in folds:
        inside = [i for i, s in enumerate(subjects) if s not in held_out]
        promp = ProMPRecognizer(**settings).fit(
            [series[i] for i in inside], [labels[i] for i in inside],
            [_duration(series[i], segments[i]) for i in inside])
        for i in (i for i, s in enumerate(subjects) if s in held_out):
            scores, stops = promp.scores(series[i], noises_m)
            sequences.append((labels[i], scores, observed_fraction(series[i], segments[i],
                                                                    stops)))
    return sequences


def _duration(series: LeaderSeries, segment) -> float:
    """Time (s) from the onset the peers see to the motion's arrival."""
    return max(segment.arrival_t - series.t[series.onset], 0.0)


def _inner_folds(labels, subjects, n_folds: int):
    """Up to ``n_folds`` subject-wise inner folds balanced by trials, given each trial's label
    and subject; None when there are fewer than two subjects or a fold's training side (the
    other folds' trials) would lack one of the labels (the ProMPs of that action could not be
    trained on it)."""
    from sim.data.folds import balanced_folds

    if len(set(subjects)) < 2:
        return None
    folds = balanced_folds(subjects, min(n_folds, len(set(subjects))))
    for held in folds:
        if {label for label, subject in zip(labels, subjects, strict=True)
                if subject not in held} != {"handover", "place"}:
            return None
    return folds


def _tune_promp(series, labels, segments, subjects, options: PeerOptions) -> dict:
    """The ProMPs' settings and thresholds: for every frame, basis size and noise level, the
    thresholds of :func:`choose_thresholds` on inner subject-wise folds; ``chosen``, the
    setting of the best inner harmonic mean, decides; ``forced``, the setting of the best
    inner :func:`forced_accuracy`, gives the forced decisions (each figure's own choice, as
    ours chooses its forced readout; ties: the fewest basis functions, then the larger
    noise). With no inner folds (:func:`_inner_folds`: a single training subject, or a fold
    whose training side would lack an action): the first candidate and the default
    thresholds, for both."""
    first = {"n_weights_per_dim": int(options.promp_weights[0]),
             "frame": options.promp_frames[0], "noise_m": float(options.promp_noises_m[0])}
    folds = _inner_folds(labels, subjects, options.inner_folds)
    if folds is None:
        defaults = ProMPRecognizer()
        chosen = {**first, "upper": defaults.upper, "lower": defaults.lower, "inner_hm": None,
                  "inner_forced_accuracy": None}
        return {"chosen": chosen, "forced": chosen, "candidates": [], "inner_folds": []}
    candidates = []
    for frame in options.promp_frames:
        for weights in options.promp_weights:
            settings = {"n_weights_per_dim": int(weights), "frame": frame}
            sequences = _promp_sequences(series, labels, segments, subjects, folds, settings,
                                         options.promp_noises_m)
            for j, noise in enumerate(options.promp_noises_m):
                column = [(label, scores[:, j], fractions)
                          for label, scores, fractions in sequences]
                upper, lower, hm = choose_thresholds(column, options.alpha)
                candidates.append({**settings, "noise_m": float(noise), "upper": upper,
                                   "lower": lower, "inner_hm": hm,
                                   "inner_forced_accuracy": forced_accuracy(column)})

    def best(figure):
        return max(candidates, key=lambda c: (c[figure], -c["n_weights_per_dim"],
                                              c["noise_m"]))

    return {"chosen": best("inner_hm"), "forced": best("inner_forced_accuracy"),
            "candidates": candidates, "inner_folds": [list(f) for f in folds]}


def demonstrations(trials, segments, kalman: KalmanConfig, moving_speed: float):
    """What the peers learn from: of training ``trials`` and their ``segments``
    (:func:`sim.data.stats.segment_wrist`), those in which the hand moves before it arrives,
    as ``(series, labels, subjects, segments, durations)``: their :class:`LeaderSeries`
    through the model's filter and moving speed (m/s), and each motion's duration from the
    onset to the arrival (s)."""
    everything = [leader_series(kalman, moving_speed, tr.t, tr.leader) for tr in trials]
    keep = [i for i, s in enumerate(everything)
            if s.onset is not None and _duration(s, segments[i]) > 0.0]
    series = [everything[i] for i in keep]
    kept_segments = [segments[i] for i in keep]
    return (series, [trials[i].label for i in keep], [trials[i].subject for i in keep],
            kept_segments,
            [_duration(s, g) for s, g in zip(series, kept_segments, strict=True)])


def fit_peers(trials, segments, kalman: KalmanConfig, moving_speed: float,
              options: PeerOptions | None = None, rng: np.random.Generator | None = None,
              progress=None) -> tuple[dict, dict]:
    """Train and tune the peers on training ``trials`` only.

    Parameters
    ----------
    trials : sequence of Trial
    segments : sequence of MotionSegment
        Each trial's leader motion (:func:`sim.data.stats.segment_wrist`).
    kalman, moving_speed : KalmanConfig, float
        The front end of the model under test (its filter, its moving speed in m/s).
    options : PeerOptions
    rng : numpy.random.Generator
        Seeds TEASER.
    progress : callable, optional
        Called with a short label after each peer.

    Returns
    -------
    peers : dict
        ``{name: recogniser}`` with ``forced`` and ``decide`` methods.
    summary : dict
        The settings chosen and how (inner-fold harmonic means).
    """
    options = options or PeerOptions()
    rng = rng if rng is not None else np.random.default_rng(0)
    report = progress or (lambda label: None)
    series, labels, subjects, kept_segments, durations = demonstrations(
        trials, segments, kalman, moving_speed)
    peers, summary = {}, {}
    if "promp" in options.peers:
        summary["promp"] = _tune_promp(series, labels, kept_segments, subjects, options)
        fitted = {}
        for role in ("chosen", "forced"):
            c = summary["promp"][role]
            key = (c["n_weights_per_dim"], c["frame"], c["noise_m"], c["upper"], c["lower"])
            if key not in fitted:
                fitted[key] = ProMPRecognizer(*key[:3], upper=key[3], lower=key[4]).fit(
                    series, labels, durations)
            fitted[role] = fitted[key]
        peers["promp"] = TwoReadouts(fitted["chosen"], fitted["forced"])
        report("interaction ProMPs")
    if "teaser" in options.peers:
        peers["teaser"] = TEASERRecognizer(
            options.teaser_rate_hz, options.teaser_points, n_kernels=options.teaser_kernels,
            random_state=int(rng.integers(2**31 - 1))).fit(series, labels, durations)
        summary["teaser"] = {"classification_points": peers["teaser"].classification_points_,
                             "consecutive_predictions":
                                 int(peers["teaser"].teaser_._consecutive_predictions)}
        report("TEASER")
    return peers, summary

"""Learning the handover model from demonstrations, as the paper does, plus calibration.

From trials in the trial layout (anything with ``t``, ``leader``, ``follower``, ``label`` and
``subject`` attributes, e.g. :class:`sim.data.recordings.Trial`):

1. the Kalman filter's noise model, fitted to the raw wrist tracks (every third one when there
   are 30 or more; :mod:`intent.kalman`);
2. every track smoothed offline (RTS) into positions and velocities;
3. each wrist's main motion segmented by speed: from the last sample below ``MOTION_FRACTION``
   of the trial's peak speed before the peak to the first one after it;
4. attractors: the mean end point of the leader's handover motions (the handover point) and of
   its place motions (the place point), and of the follower's handover motions;
5. the leader-handover and leader-place SEDS models in the blended onset frame of
   :func:`intent.recognizer.onset_frame` (``o_ref``: the mean movement origin, where the
   leader's hand first moves faster than the moving speed, as the live gate sees it) and the
   follower SEDS model (each demonstration translated to end on its attractor, as the
   SEDS reference does), K by BIC on ``[x, xdot]`` unless given;
6. the coupling (:mod:`dynamics.couplings`), over the whole of each handover trial (the leader
   causally filtered, as the live coupling sees it; the follower smoothed; every third
   sample), its GMM's K by BIC among ``COUPLING_CANDIDATES``:

   - ``meeting`` (the default): the grip offset ``delta`` (mean follower minus leader end
     point), the coupling GMM over ``[progress, speed]`` of the leader's reach, the follower's
     fraction ``lambda`` of the way to the leader's hand and its rise ``mu`` above that line
     (:mod:`dynamics.meeting`), and the speed gain ``alpha``: the smallest of
     ``COUPLING_GAINS`` within ``COUPLING_GAIN_TOLERANCE_M`` of the lowest RMSE of the coupled
     rollout against the recorded follower on the training handovers;
   - ``paper``: the paper's coupling GMM over ``[proximity, height]`` of the leader's hand
     relative to the handover point and the follower's hand ``x_F`` (world frame), read out
     as ``E[x_F | Psi]``, with the paper's ``alpha = beta = 1`` (or ``alpha`` chosen as the
     meeting coupling's with ``fit_gain``);
7. the recognizer's calibration on held-out subjects (``calibration_folds``-fold, subject-wise):
   each fold is trained as the model is, on its own training subjects only (its own Kalman
   noise model, smoothing, moving speed, onset reference, K by BIC and leader DS: nothing it
   uses comes from the subjects it holds out), and streams its held-out subjects' *raw* leader
   tracks through its causal filter, as the live recognizer will see them. The covariance
   inflation of each readout is the grid value maximising the held-out log-likelihood of its
   own action's samples; the evidence's gain and offset in each part of the reach are the
   logistic calibration of the held-out evidence there (:func:`phase_calibration`); the
   stopping rule is chosen on *cross-fitted* evidence, each fold's calibrated with the gains
   and offsets fitted to the other folds' evidence only (:func:`cross_fitted_evidence`; read
   with the covariance inflations chosen on the other folds too), so not on the evidence its
   calibration was fitted to: ``tau`` is its integrated autocorrelation time, the handover
   threshold follows from ``alpha`` and ``beta`` (Wald's), and the scale among ``2^(k/2) /
   tau``, the place threshold among Wald's and ``lower_candidates`` and the wait before a
   handover among 0 and ``handover_min_phases`` come from replaying the SPRT on it
   (:func:`choose_stopping_rule`): among those whose held-out rate of placements taken for
   handovers stays at ``alpha`` and whose predicted risk for a new partner stays at its
   per-partner equivalent (:func:`new_partner_risk`), the highest held-out HM of accuracy
   and earliness (the scale then lowered by ``scale_backoff`` half-octaves as a margin, none
   by default). The
   readout of a forced decision (:func:`intent.recognizer.forced_decision`) is the one of
   ``FORCED_READOUTS`` with the highest forced accuracy on the same cross-fitted evidence,
   replayed with the chosen stopping rule (:func:`choose_forced_readout`). Before both, the
   adaptation to a partner over a session (:mod:`intent.partner`): none or a prior weight of
   ``partner_priors``, the one whose adapted evidence, each held-out subject's trials replayed
   in the order recorded, tells the actions apart best (:func:`choose_partner_prior`); the
   stopping rule and the readout are chosen on the evidence as adapted.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial

import numpy as np
from sklearn.linear_model import LogisticRegression

from dynamics.cds import CoupledDS, ProximityHeight
from dynamics.couplings import COUPLING_KINDS, coupled_gain_rollouts
from dynamics.errors import DataError
from dynamics.gmm import fit_gmm, select_n_components_bic
from dynamics.gmr import gmr_conditioner
from dynamics.meeting import LeaderPhase, MeetingDS, meeting_fractions
from dynamics.seds import SEDSParams, seds_fit, seds_initial_rows

from .bundle import HandoverModel
from .demonstrations import MIN_DEMONSTRATION_SPAN_M, track_span_m
from .gate import GateConfig
from .kalman import FilteredTrack, KalmanConfig, filter_track, fit_kalman_config, smooth_filtered
from .partner import adapted_evidence, session_key
from .provenance import training_record
from .recognizer import (
    FORCED_READOUTS,
    MAX_EVIDENCE_NATS,
    LeaderModel,
    RecognizerConfig,
    calibrated_evidence,
    forced_decision,
    integrated_autocorrelation_time,
    leader_log_likelihood_batch,
    onset_frame,
    recognizer_initial_state,
    recognizer_step,
    sprt_thresholds,
    travelled_fraction,
)

__all__ = ["TrainingOptions", "SmoothedTrack", "smooth_trials", "motion_span", "movement_origin",
           "phase_calibration", "cross_fitted_evidence", "held_out_sprt", "harmonic_mean",
           "new_partner_risk", "choose_stopping_rule", "backed_off_scale", "held_out_forced",
           "choose_forced_readout", "evidence_forced_accuracy", "choose_partner_prior",
           "choose_coupling_gain", "coupling_tracks", "coupling_rows",
           "paper_coupling_rows", "true_runs", "training_trials", "receding_handovers",
           "train_handover_model", "InlineExecutor"]

#: Onset/arrival threshold, as a fraction of the trial's peak speed.
MOTION_FRACTION = 0.05
#: Parts of each held-out trial's moving samples at which a forced decision is scored
#: (:func:`held_out_forced`).
FORCED_FRACTIONS = tuple(round(0.1 * i, 1) for i in range(1, 11))
#: Candidate covariance inflations of the likelihood readouts.
INFLATIONS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0)
#: Candidate speed gains ``alpha`` of the coupled DS (the paper uses 1).
COUPLING_GAINS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)
#: The gain chosen is the smallest within this training RMSE (m) of the best.
COUPLING_GAIN_TOLERANCE_M = 0.001
#: Candidate K of either coupling's GMM (BIC), and its EM covariance floor (units of the data
#: squared: progress, m/s, lambda and mu for the meeting coupling, m for the paper's).
COUPLING_CANDIDATES = tuple(range(2, 9))
COUPLING_REG_COVAR = 1e-5
#: The fields a SEDS fit hands back from a worker process.
_SEDS_FIELDS = tuple(f.name for f in dataclasses.fields(SEDSParams) if f.init)


@dataclass(frozen=True)
class TrainingOptions:
    """Hyperparameters of :func:`train_handover_model` (defaults documented in the README).

    Attributes
    ----------
    n_components : int or None
        K of every SEDS model (None: BIC over ``bic_candidates``).
    coupling : {"meeting", "paper"}
        Which coupling (:mod:`dynamics.couplings`).
    coupling_components : int or None
        K of the coupling GMM (None: BIC).
    fit_gain : bool or None
        Choose the coupling's speed gain ``alpha`` on the training handovers (None: the
        coupling's default, True for the meeting coupling, False for the paper's, which keeps
        the paper's ``alpha = 1``).
    bic_candidates : tuple of int
    objective : {"mse", "likelihood"}
    direction_weight, reg : float
        SEDS objective settings (see :func:`dynamics.seds.seds_fit`; the direction term is
        used by the MSE objective only).
    alpha, beta : float
        Target rates of placements taken for handovers and of handovers taken for placements.
    clip : float
        Bound on one sample's raw evidence (nats).
    phase_edges : tuple of float
        Bins of the travelled part of the handover reach in which the evidence is calibrated
        (:func:`phase_calibration`).
    calibration_folds : int
        Subject-wise folds for the calibration (capped by the number of subjects).
    lower_candidates : tuple of float
        Place thresholds (nats, negative) tried besides Wald's ``log(beta / (1 - alpha))``
        (:func:`choose_stopping_rule`).
    handover_min_phases : tuple of float
        Parts of the handover reach (in (0, 1)) tried besides 0 as the wait before a handover
        is decided (:func:`choose_stopping_rule`).
    scale_backoff : int
        Half-octave steps by which the chosen evidence scale is lowered, as a margin against
        the optimism of choosing it on few inner placements (:func:`choose_stopping_rule`;
        0: none. docs/recognition.md measures 1 with wider candidate sets: as safe on held-out
        training subjects and earlier, but the two together missed every held-out handover of
        a small training set, so neither is the default).
    stopping_safety : {"count", "partner"}
        What makes a stopping rule safe on the inner evidence (:func:`choose_stopping_rule`):
        its rate of placements taken for handovers, or that and the predicted risk for a new
        partner (:func:`new_partner_risk`).
    partner_priors : tuple of float
        Prior weights ``N0`` (movements) of the adaptation to a partner tried besides none
        (:func:`choose_partner_prior`); empty: a model that does not adapt.
    moving_fraction, rest_fraction : float
        Speeds above which the hand counts as moving (evidence accumulates, the gate starts
        observing) and below which it counts as still, as fractions of the median peak leader
        speed. Evidence from the slow start and end of a reach is left out: there the velocity
        direction depends most on where exactly this dyad's targets are.
    max_command_speed : float
        m/s.
    """

    n_components: int | None = None
    coupling: str = "meeting"
    coupling_components: int | None = None
    fit_gain: bool | None = None
    bic_candidates: tuple = (2, 3, 4, 5, 6)
    objective: str = "likelihood"
    direction_weight: float = 0.5
    reg: float = 3e-3
    alpha: float = 0.01
    beta: float = 0.02
    clip: float = 5.0
    phase_edges: tuple = (0.0, 0.1, 0.2, 0.3, 0.5, 1.0)
    calibration_folds: int = 4
    lower_candidates: tuple = (-2.0, -1.0, -0.5)
    partner_priors: tuple = (8.0, 4.0, 2.0, 1.0)
    handover_min_phases: tuple = (0.1, 0.2, 0.3, 0.4, 0.5)
    scale_backoff: int = 0
    stopping_safety: str = "partner"
    moving_fraction: float = 0.3
    rest_fraction: float = 0.06
    max_command_speed: float = 1.5

    @property
    def gain_fitted(self) -> bool:
        """Whether the coupling's speed gain is chosen on the training handovers:
        ``fit_gain``, or where it is None the coupling's default (the meeting coupling's)."""
        return self.coupling == "meeting" if self.fit_gain is None else self.fit_gain


@dataclass(frozen=True, eq=False)
class SmoothedTrack:
    """One wrist of one trial after RTS smoothing: ``t (n,)``, ``positions (n, 3)`` (m),
    ``velocities (n, 3)`` (m/s), and the main motion ``onset``/``arrival`` sample indices."""

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    onset: int
    arrival: int


def motion_span(speeds: np.ndarray, fraction: float = MOTION_FRACTION) -> tuple[int, int]:
    """Indices of the main motion's onset and arrival from a speed profile ``(n,)`` (m/s).

    The onset is the first sample of the run at or above ``fraction`` of the peak speed that
    holds the peak, the arrival the first sample after it below that speed. NaN speeds (no
    measurement yet, e.g. a track that starts mid-reach) are not part of the motion, so that
    both indices are always finite samples: the onset is then the first finite one, and the
    arrival, where the track ends in NaN, the last finite one.

    Raises
    ------
    DataError
        No finite speed at all.
    """
    speeds = np.asarray(speeds, dtype=float)
    finite = np.isfinite(speeds)
    if not finite.any():
        raise DataError("no finite speed: the track has no measured motion")
    peak = int(np.nanargmax(speeds))
    moving = finite & (speeds >= fraction * speeds[peak])
    before = np.flatnonzero(~moving[:peak])
    after = np.flatnonzero(~moving[peak:])
    onset = int(before[-1]) + 1 if before.size else 0
    if not after.size:
        return onset, speeds.size - 1
    arrival = peak + int(after[0])
    return onset, arrival if finite[arrival] else arrival - 1


def _smoothed(config: KalmanConfig, t, filtered: FilteredTrack) -> SmoothedTrack:
    """The RTS-smoothed track of a causal filter pass ``filtered`` over samples at ``t``."""
    pos, vel = smooth_filtered(config, t, filtered)
    onset, arrival = motion_span(np.linalg.norm(vel, axis=1))
    return SmoothedTrack(np.asarray(t, float), pos, vel, onset, arrival)


def smooth_trials(config: KalmanConfig, trials, wrist: str = "leader") -> list[SmoothedTrack]:
    """RTS-smooth one wrist (``"leader"`` or ``"follower"``) of every trial."""
    return [_smoothed(config, tr.t, filter_track(config, tr.t, getattr(tr, wrist)))
            for tr in trials]


def _kalman_tracks(trials) -> list[tuple]:
    """The ``(t, positions)`` tracks the Kalman noise model is fitted to: every leader track,
    then the follower tracks of the handovers that have one; every third when there are 30 or
    more (two noise parameters need few tracks: the same fit, 3x faster)."""
    tracks = [(tr.t, tr.leader) for tr in trials]
    tracks += [(tr.t, tr.follower) for tr in trials if tr.label == "handover"
               and tr.follower is not None and np.isfinite(tr.follower).any()]
    return tracks[::3] if len(tracks) >= 30 else tracks


def _gate_settings(smoothed: list[SmoothedTrack], options: TrainingOptions
                   ) -> tuple[float, np.ndarray, list]:
    """``(moving_speed (m/s), onset_reference (3,) (m), peaks)`` of smoothed leader tracks: the
    moving speed is ``options.moving_fraction`` of the median peak speed, the onset reference
    the mean movement origin (:func:`movement_origin`), ``peaks`` each track's peak speed."""
    peaks = [np.nanmax(np.linalg.norm(s.velocities, axis=1)) for s in smoothed]
    moving_speed = options.moving_fraction * float(np.median(peaks))
    onset_reference = np.mean([movement_origin(s.positions, s.velocities, moving_speed)
                               for s in smoothed], axis=0)
    return moving_speed, onset_reference, peaks


def movement_origin(positions: np.ndarray, velocities: np.ndarray, moving_speed: float
                    ) -> np.ndarray:
    """Where a movement begins as the gate sees it: the position ``(3,)`` (m) at the first
    sample of ``positions, velocities (n, 3)`` moving faster than ``moving_speed`` (m/s); the
    first finite position if none does."""
    speeds = np.linalg.norm(velocities, axis=1)
    moving = np.flatnonzero(np.nan_to_num(speeds) > moving_speed)
    finite = np.flatnonzero(np.all(np.isfinite(positions), axis=1))
    return positions[moving[0] if moving.size else finite[0]]


def _demonstrations(tracks: list[SmoothedTrack], onset_reference=None, moving_speed=None):
    """Main motions as ``X, Xdot, attractor, reach``: translated to end on their mean end point
    (``reach`` None), or, with ``onset_reference (3,)``, read in the onset frame of
    :func:`intent.recognizer.onset_frame` (``reach``: the mean distance (m) from origin to end
    point); the attractor is the mean of the end points so read."""
    if onset_reference is None:
        attractor = np.mean([tr.positions[tr.arrival] for tr in tracks], axis=0)
        X = np.vstack([tr.positions[tr.onset:tr.arrival + 1] - tr.positions[tr.arrival]
                       + attractor for tr in tracks])
        reach = None
    else:
        origins = [movement_origin(tr.positions, tr.velocities, moving_speed) for tr in tracks]
        reach = float(np.mean([np.linalg.norm(tr.positions[tr.arrival] - o)
                               for tr, o in zip(tracks, origins, strict=True)]))
        X = np.vstack([onset_frame(tr.positions[tr.onset:tr.arrival + 1], o, onset_reference,
                                   reach) for tr, o in zip(tracks, origins, strict=True)])
        attractor = np.mean([onset_frame(tr.positions[tr.arrival], o, onset_reference, reach)
                             for tr, o in zip(tracks, origins, strict=True)], axis=0)
    V = np.vstack([tr.velocities[tr.onset:tr.arrival + 1] for tr in tracks])
    return X, V, attractor, reach


@dataclass(frozen=True, eq=False)
class _DSFit:
    """A SEDS fit under way: its K, attractor (m) and reach (m, or None) are known before the
    fit ends; ``result()`` waits for it and returns ``(params, summary)``."""

    n_components: int
    attractor: np.ndarray
    reach_m: float | None
    result: Callable[[], tuple]


def _fit_seds(X, V, n_components: int, rows, attractor, options: TrainingOptions):
    """One SEDS fit from its drawn EM start (what a worker process runs): the parameters as
    plain arrays, the fit's info and its duration (s)."""
    start = time.perf_counter()
    params, info = seds_fit(X, V, n_components, None, attractor=attractor,
                            objective=options.objective,
                            direction_weight=(options.direction_weight
                                              if options.objective == "mse" else 0.0),
                            reg=options.reg, init_rows=rows)
    return ({name: getattr(params, name) for name in _SEDS_FIELDS}, info,
            time.perf_counter() - start)


def _start_ds_fit(tracks, options: TrainingOptions, rng, executor, n_components=None,
                  onset_reference=None, moving_speed=None) -> _DSFit:
    """Choose K (BIC, unless given) and draw the EM start of one DS model from ``rng``, then
    hand the fit to ``executor``: every draw from ``rng`` happens here, in the order a
    sequential training makes it, whatever order the fits then run in."""
    X, V, attractor, reach = _demonstrations(tracks, onset_reference, moving_speed)
    start = time.perf_counter()
    if n_components is None:
        n_components = options.n_components
    bic_s = None
    if n_components is None:
        n_components, _, _, _ = select_n_components_bic(
            np.hstack([X - attractor, V]), options.bic_candidates, rng, map_fn=executor.map)
        bic_s = time.perf_counter() - start
    rows = seds_initial_rows(X, V, n_components, rng, attractor=attractor)
    future = executor.submit(_fit_seds, X, V, n_components, rows, attractor, options)

    def result():
        fields, info, fit_s = future.result()
        params = SEDSParams(**fields)
        return params, {"K": params.n_components, "samples": int(X.shape[0]),
                        "reach_m": reach, "objective": info["objective"],
                        "max_sym_eig": params.max_sym_eigenvalue, "bic_s": bic_s,
                        "fit_s": fit_s}

    return _DSFit(n_components, attractor, reach, result)


def coupling_tracks(trials, leaders, followers: list[SmoothedTrack], moving_speed: float
                    ) -> list[tuple]:
    """``[(t, leader positions, leader velocities, origin, follower positions)]`` of handover
    ``trials``, from their leader tracks (anything with ``positions`` and ``velocities``, e.g.
    :class:`intent.kalman.FilteredTrack`) and smoothed follower tracks; finite rows only, the
    origin found as the gate finds it."""
    tracks = []
    for trial, lead, fol in zip(trials, leaders, followers, strict=True):
        ok = np.all(np.isfinite(lead.positions), axis=1) & np.all(
            np.isfinite(lead.velocities), axis=1) & np.all(np.isfinite(fol.positions), axis=1)
        origin = movement_origin(lead.positions[ok], lead.velocities[ok], moving_speed)
        tracks.append((np.asarray(trial.t)[ok], lead.positions[ok], lead.velocities[ok], origin,
                       fol.positions[ok]))
    return tracks


def coupling_rows(track, phase: LeaderPhase, offset) -> np.ndarray:
    """Rows ``[progress, speed, lambda, mu]`` ``(n, 4)`` of one :func:`coupling_tracks` track:
    the meeting coupling's training data (:mod:`dynamics.meeting`)."""
    _, positions, velocities, origin, follower = track
    fractions = meeting_fractions(positions, follower, follower[0], offset)
    return np.column_stack([phase(positions, velocities, origin), fractions])


def paper_coupling_rows(track, psi: ProximityHeight) -> np.ndarray:
    """Rows ``[proximity, height, x_F, y_F, z_F]`` ``(n, 5)`` (m) of one
    :func:`coupling_tracks` track: the paper's coupling's training data, ``Psi`` of the
    leader's hand about the handover point and the follower's hand in the world."""
    _, positions, _, _, follower = track
    return np.column_stack([psi(positions), follower])


def choose_coupling_gain(cds, tracks, gains=COUPLING_GAINS,
                         tolerance_m: float = COUPLING_GAIN_TOLERANCE_M) -> tuple[float, dict]:
    """The speed gain ``alpha`` of a coupling: the smallest of ``gains`` whose mean RMSE (m)
    between the follower it drives from the recorded follower's start along each of ``tracks``
    (``[(t, positions, velocities, origin, follower)]``, the training handovers) and the
    recorded follower is within ``tolerance_m`` of the best (a gentler robot for no measurable
    loss); returns it and ``{alpha: mean RMSE (m), None for a gain whose rollout diverges}``.
    Every gain's rollout of a track is run in one pass
    (:func:`dynamics.couplings.coupled_gain_rollouts`).

    Raises
    ------
    DataError
        When the rollout diverges at every gain (explicit Euler on a steep follower DS).
    """
    gains = sorted(float(g) for g in gains)
    per_track = []
    for t, positions, velocities, origin, follower in tracks:
        # A diverging rollout overflows on its way: expected, and handled below.
        with np.errstate(over="ignore", invalid="ignore"):
            rollouts = coupled_gain_rollouts(cds, t, positions, velocities, origin,
                                             follower[0], gains)
            per_track.append(np.sqrt(np.mean(np.sum((rollouts - follower) ** 2, axis=2),
                                             axis=1)))
    # A high gain's explicit-Euler rollout can diverge (a steep follower DS fitted to a few
    # handovers): no candidate, and no number in the summary.
    scores = {g: (rmse if math.isfinite(rmse) else None) for g, rmse in
              zip(gains, np.mean(per_track, axis=0).tolist(), strict=True)}
    finite = {g: rmse for g, rmse in scores.items() if rmse is not None}
    if not finite:
        raise DataError("the coupled follower's rollout diverges on the training handovers at "
                        f"every speed gain tried ({', '.join(f'{g:g}' for g in gains)})",
                        field="label")
    best = min(finite.values())
    return next(g for g, rmse in finite.items() if rmse <= best + tolerance_m), scores


def _fold_front_end(train_trials, held_out_trials, options: TrainingOptions) -> dict:
    """What a calibration fold learns before its leader DS, from its own training trials only
    (what a worker process runs): the Kalman noise model fitted to their tracks, their leader
    tracks filtered and RTS-smoothed with it, the moving speed and onset reference from those,
    and the held-out subjects' raw leader tracks through that fold's causal filter."""
    kalman = fit_kalman_config(_kalman_tracks(train_trials))
    smoothed = [_smoothed(kalman, tr.t, filter_track(kalman, tr.t, tr.leader))
                for tr in train_trials]
    moving_speed, onset_reference, _ = _gate_settings(smoothed, options)
    held_out = []
    for tr in held_out_trials:
        track = filter_track(kalman, tr.t, tr.leader)
        held_out.append((track.positions, track.velocities,
                         np.array([event == "update" for event in track.events])))
    return {"kalman": {"accel_sd": kalman.accel_sd, "measurement_sd": kalman.measurement_sd},
            "smoothed": smoothed, "moving_speed": moving_speed,
            "onset_reference": onset_reference, "held_out": held_out}


@dataclass(frozen=True, eq=False)
class _CalibrationFold:
    """One subject-wise calibration fold under way: the indices of its held-out trials, its
    subjects, its own front end (:func:`_fold_front_end`) and its leader DS fits (K by BIC on
    its own training trials unless ``TrainingOptions.n_components`` is given)."""

    held_out: list
    subjects: tuple
    front: dict
    fits: dict


#: Draws of the calibration folds tried while one leaves a fold's training side without an
#: action, before the training goes without calibration.
CALIBRATION_FOLD_DRAWS = 100


def _calibration_split(trials, n_folds: int, rng) -> list[set] | None:
    """The held-out subjects of each calibration fold: ``rng``'s permutation of the subjects
    cut in ``n_folds`` parts, drawn again while some fold's training side would lack one of
    the actions (a leader DS of each is fitted on it); None when ``n_folds < 2``, when fewer
    than two subjects perform one of the actions, or when no draw of
    :data:`CALIBRATION_FOLD_DRAWS` keeps both on every fold's training side."""
    subjects = np.array(sorted({tr.subject for tr in trials}))
    performing = [{tr.subject for tr in trials if tr.label == label}
                  for label in ("handover", "place")]
    if n_folds < 2 or min(len(having) for having in performing) < 2:
        return None
    for _ in range(CALIBRATION_FOLD_DRAWS):
        split = [set(fold.tolist()) for fold in np.array_split(rng.permutation(subjects),
                                                               n_folds)]
        if all(having - held for held in split for having in performing):
            return split
    return None


def _start_calibration_fits(trials, options: TrainingOptions, rng, executor
                            ) -> list[_CalibrationFold]:
    """The subject-wise calibration folds and their leader DS refits, under way (empty when
    :func:`_calibration_split` finds none: fewer than two subjects performing each action).

    Nothing a fold uses comes from its held-out subjects: its Kalman noise model, its
    smoothing, moving speed, onset reference, reaches and K are its own training trials',
    computed as :func:`train_handover_model` computes the model's from all of them. The
    folds' front ends run on ``executor`` side by side; every draw from ``rng`` (the folds,
    then each fold's BIC and EM starts) is made here, in fold order."""
    n_subjects = len({tr.subject for tr in trials})
    split = _calibration_split(trials, min(options.calibration_folds, n_subjects), rng)
    if split is None:
        return []
    splits = []
    for held in split:
        train = [tr for tr in trials if tr.subject not in held]
        test_idx = [i for i, tr in enumerate(trials) if tr.subject in held]
        splits.append((tuple(sorted(held)), train, test_idx, executor.submit(
            _fold_front_end, train, [trials[i] for i in test_idx], options)))
    folds = []
    for held, train, test_idx, future in splits:
        front = future.result()
        fits = {label: _start_ds_fit([s for s, tr in zip(front["smoothed"], train, strict=True)
                                      if tr.label == label], options, rng, executor,
                                     onset_reference=front["onset_reference"],
                                     moving_speed=front["moving_speed"])
                for label in ("handover", "place")}
        folds.append(_CalibrationFold(test_idx, held, front, fits))
    return folds


def _calibrate(trials, folds: list[_CalibrationFold], options: TrainingOptions):
    """Held-out covariance inflations and evidence (see the module docstring) from the folds of
    :func:`_start_calibration_fits`: returns both inflations, ``[(label, d (n,), phase (n,),
    fold, session)]`` per held-out trial (clipped raw evidence of its moving samples, their
    travelled part of the fold's handover reach, the index of the fold that held it out and
    ``(subject, (start time, trial id))``, its partner and when it was recorded), the same
    evidence with the inflations chosen without each fold (``{fold: [...]}``) and a
    summary. Each held-out trial is read as its fold's recognizer would read it: through the
    fold's filter, moving above the fold's moving speed, in the fold's onset frame."""
    if not folds:
        return 1.0, 1.0, [], {}, {"folds": 0}
    held_out = {"handover": [], "place": []}
    for k, fold in enumerate(folds):
        models = {label: (fit.result()[0], fit.reach_m) for label, fit in fold.fits.items()}
        front = fold.front
        for i, (positions, velocities, updated) in zip(fold.held_out, front["held_out"],
                                                       strict=True):
            origin = movement_origin(positions, velocities, front["moving_speed"])
            moving = (np.linalg.norm(velocities, axis=1) > front["moving_speed"]) & updated
            session = session_key(trials[i])
            held_out[trials[i].label].append((positions[moving], velocities[moving], origin,
                                              models, front["onset_reference"], k, session))
    # Each readout's inflation: the best held-out log-likelihood of its own action's samples,
    # pooled over the folds (the model's), and without each fold in turn (for the cross-fitted
    # evidence the stopping rule is chosen on: not even the inflation has seen that fold).
    scores = {label: np.zeros((len(folds), len(INFLATIONS))) for label in held_out}
    for label, items in held_out.items():
        for pos, vel, origin, models, reference, k, _ in items:
            if pos.shape[0]:
                for j, c in enumerate(INFLATIONS):
                    ll = leader_log_likelihood_batch(
                        LeaderModel(models[label][0], c, reference, models[label][1]),
                        pos, vel, origin)
                    scores[label][k, j] += np.sum(np.maximum(ll, -1e6))

    def chosen(exclude=None) -> tuple[float, float]:
        return tuple(INFLATIONS[int(np.argmax(scores[label].sum(axis=0) - (
            scores[label][exclude] if exclude is not None else 0.0)))]
            for label in ("handover", "place"))

    def evidence_with(inflations) -> list:
        evidence = []
        for label in ("handover", "place"):
            for pos, vel, origin, models, reference, k, session in held_out[label]:
                if pos.shape[0] > 2:
                    readouts = [LeaderModel(models[name][0], c, reference, models[name][1])
                                for name, c in zip(("handover", "place"), inflations,
                                                   strict=True)]
                    d = (leader_log_likelihood_batch(readouts[0], pos, vel, origin)
                         - leader_log_likelihood_batch(readouts[1], pos, vel, origin))
                    ok = np.isfinite(d)
                    phase = travelled_fraction(pos, origin, models["handover"][1])
                    evidence.append((label, np.clip(d[ok], -options.clip, options.clip),
                                     phase[ok], k, session))
        return evidence

    best = chosen()
    by_inflation = {best: evidence_with(best)}
    without = {}
    for k in range(len(folds)):
        inflations = chosen(k)
        if inflations not in by_inflation:
            by_inflation[inflations] = evidence_with(inflations)
        without[k] = by_inflation[inflations]
    evidence = by_inflation[best]
    settings = [{"held_out": list(fold.subjects), **fold.front["kalman"],
                 "moving_speed": fold.front["moving_speed"],
                 "onset_reference": fold.front["onset_reference"].tolist(),
                 "K": {label: fit.n_components for label, fit in fold.fits.items()},
                 "reach_m": {label: fit.reach_m for label, fit in fold.fits.items()},
                 "inflation_without_fold": dict(zip(("handover", "place"), chosen(k),
                                                    strict=True))}
                for k, fold in enumerate(folds)]
    return best[0], best[1], evidence, without, {"folds": len(folds),
                                                 "held_out_trials": len(trials),
                                                 "fold_settings": settings}


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index pairs of the maximal runs of True in a boolean ``(n,)`` array."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask).astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _logistic_offset_and_slope(evidence) -> tuple[float, float] | None:
    """``(b, a)`` of ``P(handover | d) = sigmoid(a (d + b))`` fitted to ``[(label, d (n,))]``,
    every trial and both actions weighted equally; None without samples of both actions."""
    evidence = [(label, d) for label, d in evidence if d.size]
    labels = [label for label, _ in evidence]
    if len(set(labels)) < 2:
        return None
    d = np.concatenate([d for _, d in evidence])
    y = np.concatenate([np.full(d.size, label == "handover") for label, d in evidence])
    weight = np.concatenate([np.full(d.size, 1.0 / (d.size * labels.count(label)))
                             for label, d in evidence])
    fit = LogisticRegression(C=1e6).fit(d[:, None], y, sample_weight=weight / weight.mean())
    a, c = float(fit.coef_[0, 0]), float(fit.intercept_[0])
    return (c / a if a != 0.0 else 0.0), a


def phase_calibration(evidence, clip: float, edges) -> tuple[tuple, tuple]:
    """Gains and offsets per bin of the travelled part of the reach: held-out evidence
    ``[(label, d (n,), phase (n,))]`` (clipped nats, ``phase`` the travelled part ``w_h`` of
    the handover reach) -> ``(gains, offsets)``, one per bin of ``edges``.

    In each bin, ``P(handover | d) = sigmoid(a_j (d + b_j))`` is fitted by logistic regression
    with every trial and both actions weighted equally; ``g_j = a_j / max_i a_i``, 0 where
    ``a_j <= 0`` (evidence that does not separate the actions, or separates them the wrong
    way, is not used), and ``b_j`` is bounded to ``0.9 clip``. A bin without samples of both
    actions takes the previous bin's calibration (the first: gain 0).
    """
    edges = np.asarray(edges, dtype=float)
    fits = []
    for j, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        last = j == edges.size - 2  # as the live recognizer: the last bin takes all beyond
        binned = [(label, d[(phase >= lo) & ((phase < hi) | last)])
                  for label, d, phase in evidence]
        fit = _logistic_offset_and_slope(binned)
        fits.append(fit if fit is not None else (fits[-1] if fits else (0.0, 0.0)))
    top = max((a for _, a in fits), default=0.0)
    if not top > 0.0:
        raise DataError("the held-out evidence does not separate the actions in any part of "
                         "the reach: the leader models cannot tell a handover from a placement")
    gains = tuple(float(max(a, 0.0) / top) for _, a in fits)
    offsets = tuple(float(np.clip(b, -0.9 * clip, 0.9 * clip)) if g > 0.0 else 0.0
                    for (b, _), g in zip(fits, gains, strict=True))
    return gains, offsets


def held_out_sprt(evidence, scale: float, upper: float, lower: float,
                  min_phase: float = 0.0) -> dict:
    """Replay the live recognizer on held-out evidence sequences (``[(label, d (n,))]`` or
    ``[(label, d (n,), phase (n,))]``: the calibrated evidence of the moving samples in time
    order, those of gain 0 left out, :func:`intent.recognizer.calibrated_evidence`, with each
    sample's travelled part of the handover reach): ``S`` accumulates ``scale * d`` within
    ``[lower, upper]``; a trial counts as a handover if ``S`` reaches ``upper`` at a sample
    whose phase is at least ``min_phase`` (the robot would have engaged), else as a placement.

    Returns the rates of placements taken for handovers and of missed handovers, the median
    fraction of the moving samples seen when a handover was recognised, the median and the
    mean over every trial of the fraction seen at its final decision, as ``resonance
    evaluate`` times it (a handover when it is decided; a placement when ``S`` first reaches
    ``lower``, or at the end of the movement if it never does), the :func:`harmonic_mean`
    of the accuracy and that mean, and ``placement_peaks``: per placement, its partner (the
    first entry of an item's fourth element, ``(partner, order)``; None without one) and the
    highest ``S`` it reached once the wait was over, before the cap at ``upper`` (nats; at
    least ``upper`` for a placement taken for a handover, ``lower`` if it never got past the
    wait).
    """
    false, missed, fractions, decisions, peaks = [], [], [], [], []
    for item in evidence:
        label, d = item[0], item[1]
        if min_phase > 0.0 and len(item) < 3:
            raise ValueError("a minimum phase needs each sample's phase")
        ready = (np.asarray(item[2]) >= min_phase if min_phase > 0.0
                 else np.ones(d.size, dtype=bool))
        S, reached, placed, peak = 0.0, None, None, lower
        for i, value in enumerate(scale * d):
            raised = max(S + value, lower)
            S = min(raised, upper)
            if ready[i]:
                peak = max(peak, raised)
                if S >= upper:
                    reached = i
                    break
            if S <= lower and placed is None:
                placed = i
        if label == "place":
            false.append(reached is not None)
            peaks.append((item[3][0] if len(item) > 3 else None, peak))
        else:
            missed.append(reached is None)
            if reached is not None:
                fractions.append((reached + 1) / d.size)
        if d.size:
            final = reached if reached is not None else (placed if placed is not None
                                                         else d.size - 1)
            decisions.append((final + 1) / d.size)
    wrong = sum(false) + sum(missed)
    accuracy = 1.0 - wrong / len(evidence) if evidence else 1.0
    mean_decision = float(np.mean(decisions)) if decisions else 1.0
    return {"scale": scale, "lower": lower, "min_phase": min_phase,
            "false_handover": float(np.mean(false)) if false else 0.0,
            "missed_handover": float(np.mean(missed)) if missed else 0.0,
            "median_fraction": float(np.median(fractions)) if fractions else 1.0,
            "median_decision": float(np.median(decisions)) if decisions else 1.0,
            "mean_decision": mean_decision,
            "hm": harmonic_mean(accuracy, mean_decision), "placement_peaks": peaks}


def new_partner_risk(placement_peaks, upper: float) -> float | None:
    """The probability that a new partner's placements take ``S`` to ``upper`` at least once,
    predicted from the held-out partners' (``[(partner, peak)]``, :func:`held_out_sprt`'s
    ``placement_peaks``): each partner's highest peak is taken as a draw from a normal
    distribution of unknown mean and spread, and a new partner's as the next draw (Student's
    t predictive, ``n - 1`` degrees of freedom for ``n`` partners). Counting the placements
    that crossed cannot tell a rule whose held-out placements all stayed far below the
    threshold from one whose worst came within a hair of it; this can. None with fewer than
    three partners (two give a spread of one degree of freedom, a Cauchy predictive that
    hardly any rule passes: counting decides then)."""
    from scipy.stats import t as student_t

    worst: dict = {}
    for partner, peak in placement_peaks:
        worst[partner] = max(worst.get(partner, -np.inf), peak)
    n = len(worst)
    if n < 3 or None in worst:
        return None
    values = np.fromiter(worst.values(), dtype=float)
    spread = max(float(np.std(values, ddof=1)), 1e-9) * np.sqrt(1.0 + 1.0 / n)
    return float(student_t.sf((upper - float(values.mean())) / spread, df=n - 1))


def harmonic_mean(accuracy, earliness):
    """``HM = 2 acc (1 - e) / (acc + 1 - e)`` of an accuracy and an earliness ``e`` (the mean
    fraction seen at the decision), both in [0, 1]; 0 where both terms are 0 (the early
    classification literature's summary, as :mod:`sim.replay.compare` reports it). Floats
    give a float; arrays (broadcast together) an array, elementwise."""
    accuracy, earliness = np.asarray(accuracy, float), np.asarray(earliness, float)
    total = accuracy + 1.0 - earliness
    hm = np.divide(2.0 * accuracy * (1.0 - earliness), total,
                   out=np.zeros(np.broadcast(accuracy, earliness).shape), where=total > 0.0)
    return float(hm) if hm.ndim == 0 else hm


def choose_stopping_rule(evidence, tau: float, upper: float, lowers, alpha: float,
                         min_phases=(0.0,), steps: int = 9, backoff: int = 0,
                         safety: str = "count") -> tuple[float, float, float, list[dict]]:
    """The evidence scale, the place threshold and the part of the handover reach before which
    no handover is decided, from the candidates ``2^(k/2) / tau`` (``k = 0 .. steps-1``, at
    most 1: half-octave steps up to 16 / tau), ``lowers`` (nats, negative; the first is
    Wald's) and ``min_phases`` (in [0, 1), the first 0), by replaying the SPRT on held-out
    evidence (:func:`held_out_sprt`).

    ``1 / tau`` makes ``S`` an honest log-likelihood ratio for correlated samples but decides
    late; larger scales decide earlier and risk more errors. The place threshold is also the
    floor of ``S``: a shallower one declares a placement sooner and lets a handover whose
    first samples looked like a placement recover sooner, at the price of less margin for a
    placement whose evidence turns positive for a while. Waiting for a part of the reach
    before deciding a handover keeps such a placement from engaging the robot early in the
    reach, where the actions are told apart least, and so lets a larger scale be safe. Among
    the candidates whose held-out rate of placements taken for handovers is at most
    ``alpha``: the highest held-out HM (the :func:`harmonic_mean` of accuracy and the mean
    fraction seen at the decision: an earlier decision may cost a held-out handover if it
    gains more earliness than that costs accuracy), then the fewest missed handovers, the
    earliest median decision, the largest scale, the deepest threshold and the shortest wait;
    ``(1 / tau, lowers[0], min_phases[0])`` when none is. The chosen scale is then lowered
    by ``backoff`` half-octave steps (not below ``1 / tau``): chosen on few inner placements,
    the safest-looking rule is optimistic for a new subject (with each training subject held
    out in turn, the rule chosen on the others took 9 of 144 placements for handovers on the
    shipped dataset, 3 with ``safety="partner"``; docs/recognition.md). ``safety="partner"``
    asks more of a candidate: its :func:`new_partner_risk` must also be at most
    ``1 - (1 - alpha)^m``, the chance that a partner with ``m`` placements (the held-out
    partners' mean count) has one taken for a handover when each is at ``alpha``; when no
    candidate is safe so, the one of least risk (then the smallest scale, the longest wait,
    the deepest threshold) is chosen. Returns them and every candidate's replay, each with
    its ``"partner_risk"`` (None where it is not estimated) and whether it was ``"safe"``
    (none is when the fallback was taken).
    """
    if safety not in ("count", "partner"):
        raise ValueError(f"safety must be 'count' or 'partner', got {safety!r}")
    lowers = [float(v) for v in lowers]
    min_phases = [float(v) for v in min_phases]
    trials = [held_out_sprt(evidence, min(2.0 ** (k / 2) / tau, 1.0), upper, lower, wait)
              for wait in min_phases for lower in lowers for k in range(steps)]
    peaks = [t.pop("placement_peaks") for t in trials]
    for t, placements in zip(trials, peaks, strict=True):
        t["partner_risk"] = (new_partner_risk(placements, upper) if safety == "partner"
                             else None)
    feasible = [t for t in trials if t["false_handover"] <= alpha]
    by_risk = any(t["partner_risk"] is not None for t in trials)
    if by_risk:
        per_partner = len(peaks[0]) / len({partner for partner, _ in peaks[0]})
        allowed = 1.0 - (1.0 - alpha) ** per_partner
        feasible = [t for t in feasible if t["partner_risk"] <= allowed]
    for t in trials:
        t["safe"] = any(t is f for f in feasible)
    if by_risk:
        if not feasible:
            least = min(trials, key=lambda t: (t["partner_risk"], t["scale"], -t["min_phase"],
                                               t["lower"]))
            return (backed_off_scale(least["scale"], tau, backoff), least["lower"],
                    least["min_phase"], trials)
    if not feasible:
        return 1.0 / tau, lowers[0], min_phases[0], trials
    best = min(feasible, key=lambda t: (-t["hm"], t["missed_handover"], t["median_decision"],
                                        -t["scale"], t["lower"], t["min_phase"]))
    return backed_off_scale(best["scale"], tau, backoff), best["lower"], best["min_phase"], trials


def stopping_rule_safe(calibration: dict) -> bool:
    """Whether a training summary's ``calibration`` chose a stopping rule that was safe on its
    held-out training subjects (:func:`choose_stopping_rule`'s ``"safe"``); True without
    candidates (no calibration: nothing was chosen) and for summaries from before it."""
    replays = calibration.get("held_out_replays", [])
    return not replays or any(r.get("safe", True) for r in replays)


def backed_off_scale(scale: float, tau: float, backoff: int) -> float:
    """``scale`` lowered by ``backoff`` half-octave steps, not below ``1 / tau``."""
    return max(scale / 2.0 ** (backoff / 2), 1.0 / tau)


def held_out_forced(evidence, recognizer: RecognizerConfig, fractions=FORCED_FRACTIONS
                    ) -> dict:
    """Forced accuracy of every readout of ``FORCED_READOUTS`` on held-out evidence.

    Each trial of ``evidence`` (``[(label, e (n,), phase (n,))]``: calibrated evidence of the
    moving samples in time order, bins of gain 0 left out, and each sample's travelled part
    ``w_h`` of the handover reach) is streamed through :func:`intent.recognizer.recognizer_step`
    with the stopping rule of ``recognizer`` (its ``evidence_scale``, ``upper``, ``lower`` and
    ``handover_min_phase``; ``e`` counted as calibrated, without a second calibration), and
    forced to decide (:func:`intent.recognizer.forced_decision`) once ``round(f n)`` of its
    ``n`` samples are seen, for each ``f`` of ``fractions`` (in (0, 1]; none seen: ``place``).

    Returns ``{readout: {"accuracy": mean over trials and fractions, "by_fraction": {"0.1":
    accuracy, ...}}}``.
    """
    replay = dataclasses.replace(recognizer, clip=MAX_EVIDENCE_NATS, phase_edges=(0.0, 1.0),
                                 phase_gains=(1.0,), phase_offsets=(0.0,))
    hits = {readout: np.zeros(len(fractions)) for readout in FORCED_READOUTS}
    for label, e, phase, *_ in evidence:
        states, state = [recognizer_initial_state()], recognizer_initial_state()
        for value, w in zip(e, phase, strict=True):
            state, _ = recognizer_step(replay, state, float(value), 0.0, True, float(w))
            states.append(state)
        for j, f in enumerate(fractions):
            seen = states[int(round(f * len(e)))]
            for readout in FORCED_READOUTS:
                hits[readout][j] += forced_decision(seen, readout) == label
    n = max(len(evidence), 1)
    return {readout: {"accuracy": float(hits[readout].mean() / n),
                      "by_fraction": {str(f): float(h / n) for f, h in zip(
                          fractions, hits[readout], strict=True)}}
            for readout in FORCED_READOUTS}


def choose_forced_readout(evidence, recognizer: RecognizerConfig) -> tuple[str, dict]:
    """The readout of ``FORCED_READOUTS`` with the highest forced accuracy on held-out evidence
    (:func:`held_out_forced`, mean over the fractions 0.1, ..., 1.0 of each trial's moving
    samples), the earlier in ``FORCED_READOUTS`` on a tie; returns it and every readout's
    scores. Only what the recognizer answers when forced depends on it."""
    scores = held_out_forced(evidence, recognizer)
    best = max(FORCED_READOUTS, key=lambda r: (scores[r]["accuracy"],
                                               -FORCED_READOUTS.index(r)))
    return best, scores


def evidence_forced_accuracy(evidence, fractions=FORCED_FRACTIONS) -> float:
    """Forced accuracy of the sign of the summed evidence alone (no stopping rule: ``L``'s
    sign, the readout whose answer no threshold or scale changes) on held-out evidence
    ``[(label, e (n,), ...)]``, read once ``round(f n)`` of each trial's ``n`` samples are
    seen, mean over ``fractions`` and trials (none seen, or a sum of 0: ``place``)."""
    hits = 0
    for label, e, *_ in evidence:
        total = np.concatenate([[0.0], np.cumsum(e)])
        hits += sum((total[int(round(f * e.size))] > 0.0) == (label == "handover")
                    for f in fractions)
    return float(hits / max(len(evidence) * len(fractions), 1))


def choose_partner_prior(evidence, edges, priors) -> tuple[float | None, dict]:
    """The adaptation to a partner (:mod:`intent.partner`): ``None`` (none) or one of
    ``priors`` (``N0``, movements), the one whose adapted held-out evidence
    (:func:`intent.partner.adapted_evidence`, ``[(label, e (n,), phase (n,), (partner,
    order))]``, each held-out partner's trials in the order they were recorded) tells the
    actions apart best: the highest :func:`evidence_forced_accuracy`, a tie to no adaptation,
    then to the larger prior (the less adaptation). Returns it and every candidate's score
    (``"none"`` for no adaptation)."""
    candidates = [None, *sorted((float(p) for p in priors), reverse=True)]
    scores = {c: evidence_forced_accuracy(adapted_evidence(evidence, edges, c))
              for c in candidates}
    best = max(candidates, key=lambda c: (scores[c], -candidates.index(c)))
    return best, {("none" if c is None else f"{c:g}"): score for c, score in scores.items()}


def cross_fitted_evidence(evidence, recognizer: RecognizerConfig, options: TrainingOptions,
                          without=None) -> tuple[list, bool]:
    """The held-out evidence as a recognizer calibrated *without* it counts it:
    ``[(label, e (n,), phase (n,), session)]`` fold by fold (in increasing fold order), ``e`` the
    :func:`intent.recognizer.calibrated_evidence` of each trial (NaN in bins of gain 0) under
    the gains and offsets of :func:`phase_calibration` fitted to the other calibration folds'
    evidence only (``evidence``: ``[(label, d, phase, fold, session)]``, what
    :func:`_calibrate` returns, ``session`` kept in the result; ``without``, optional:
    ``{fold: evidence}``, the evidence as read with the covariance inflations chosen without
    that fold, used for that fold and its complement). The evidence scale (and ``tau``) are
    then chosen on evidence whose calibration never saw it, not on the evidence the gains and
    offsets were fitted to. Returns it and whether every fold could be so calibrated (a fold
    whose complement does not separate the actions takes the calibration of all folds, and
    the flag is False)."""
    folds = sorted({item[3] for item in evidence})
    counted, crossed = [], len(folds) > 1
    for k in folds:
        source = evidence if without is None else without[k]
        config = recognizer
        if len(folds) > 1:
            try:
                gains, offsets = phase_calibration(
                    [(label, d, phase) for label, d, phase, fold, *_ in source if fold != k],
                    options.clip, options.phase_edges)
                config = dataclasses.replace(recognizer, phase_gains=gains,
                                             phase_offsets=offsets)
            except DataError:
                crossed = False
        counted += [(label, calibrated_evidence(config, d, phase), phase, *rest)
                    for label, d, phase, fold, *rest in source if fold == k]
    return counted, crossed


def _calibrated_recognizer(evidence, options: TrainingOptions, moving_speed: float,
                           handover_reach: float, without=None
                           ) -> tuple[RecognizerConfig, float, list[dict], dict, dict, bool]:
    """The recognizer calibrated on the held-out evidence ``[(label, d (n,), phase (n,),
    fold, session)]`` (step 7 of the module docstring): returns it, ``tau``, the held-out SPRT
    replays of the candidate evidence scales, every forced readout's held-out scores
    (:func:`choose_forced_readout`), every partner prior's (:func:`choose_partner_prior`) and
    whether they were cross-fitted (:func:`cross_fitted_evidence`)."""
    upper, lower = sprt_thresholds(options.alpha, options.beta)
    if evidence:
        gains, offsets = phase_calibration([(label, d, phase) for label, d, phase, *_ in evidence],
                                           options.clip, options.phase_edges)
        phases = {"phase_edges": tuple(options.phase_edges), "phase_gains": gains,
                  "phase_offsets": offsets}
    else:
        phases = {}
    recognizer = RecognizerConfig(evidence_scale=1.0, clip=options.clip, upper=upper,
                                  lower=lower, moving_speed=moving_speed,
                                  phase_reach_m=handover_reach, **phases)
    # The held-out evidence as a recognizer calibrated without it counts it, bins of gain 0
    # left out; its autocorrelation is measured within the runs of counted samples.
    counted, crossed = cross_fitted_evidence(evidence, recognizer, options, without)
    calibrated = [(label, e[np.isfinite(e)], phase[np.isfinite(e)], *rest)
                  for label, e, phase, *rest in counted]
    tau = max(integrated_autocorrelation_time(
        [e[a:b] for _, e, *_ in counted for a, b in true_runs(np.isfinite(e))]), 1.0)
    # Adapting to each held-out partner over their trials, if that tells the actions apart
    # better; the stopping rule and the forced readout are chosen on the evidence as counted.
    prior, partner_scores = choose_partner_prior(calibrated, recognizer.phase_edges,
                                                 options.partner_priors)
    calibrated = adapted_evidence(calibrated, recognizer.phase_edges, prior)
    lowers = (lower, *(v for v in options.lower_candidates if v != lower))
    waits = (0.0, *(v for v in options.handover_min_phases if v != 0.0))
    scale, lower, wait, replays = (
        choose_stopping_rule(calibrated, tau, upper, lowers, options.alpha, waits,
                             backoff=options.scale_backoff, safety=options.stopping_safety)
        if calibrated else (1.0, lower, 0.0, []))
    recognizer = dataclasses.replace(recognizer, evidence_scale=scale, lower=lower,
                                     handover_min_phase=wait, partner_prior=prior)
    readout, forced = (choose_forced_readout(calibrated, recognizer) if calibrated
                       else (recognizer.forced_readout, {}))
    return (dataclasses.replace(recognizer, forced_readout=readout), tau, replays, forced,
            partner_scores, crossed)


class _StageClock:
    """Wall time (s) of each training stage, in order, each reported to ``progress`` as it
    ends (the summary's ``stages_s``)."""

    def __init__(self, progress):
        self.progress = progress or (lambda label: None)
        self.seconds = {}

    @contextmanager
    def stage(self, label: str):
        start = time.perf_counter()
        yield
        self.seconds[label] = time.perf_counter() - start
        self.progress(label)


class InlineExecutor:
    """Runs every task at once in the calling process: the default executor of
    :func:`train_handover_model` (the ``submit`` and ``map`` of
    :class:`concurrent.futures.Executor`, without processes)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as error:
            future.set_exception(error)
        return future

    def map(self, fn, *iterables, chunksize: int = 1):
        return map(fn, *iterables)


def _check_leader_moves(trial) -> None:
    """Refuse a training trial whose leader wrist spans less than
    :data:`~intent.demonstrations.MIN_DEMONSTRATION_SPAN_M`: a still or missing track
    demonstrates nothing, and training on it would go on without a word."""
    span = track_span_m(trial.leader) or 0.0
    if span < MIN_DEMONSTRATION_SPAN_M:
        where = getattr(trial, "where", None) or f"trial {trial.trial_id}"
        raise DataError(f"the leader moves {1e3 * span:.3g} mm over the whole trial, and a "
                        f"{trial.label} is a reach of tens of centimetres: not a "
                        "demonstration (leave it out of the manifest)", where, field="leader")


def training_trials(trials) -> tuple[list, list, list]:
    """The handover trials, the place trials and the handover trials with follower data of
    ``trials``, refused if the model cannot be trained on them: fewer than 2 handover trials
    with follower data, fewer than 2 place trials, or a trial whose leader does not move
    (:data:`~intent.demonstrations.MIN_DEMONSTRATION_SPAN_M`).

    Raises
    ------
    DataError
        Field ``label``, with the counts found; field ``leader``, naming the still trial.
    """
    handover = [tr for tr in trials if tr.label == "handover"]
    place = [tr for tr in trials if tr.label == "place"]
    with_follower = [tr for tr in handover if tr.follower is not None
                     and np.isfinite(tr.follower).any()]
    if len(handover) < 2 or len(place) < 2 or len(with_follower) < 2:
        raise DataError(f"training needs at least 2 handover trials with follower data and 2 "
                        f"place trials; the dataset has {len(handover)} handover trials "
                        f"({len(with_follower)} with follower data) and {len(place)} place "
                        f"trials", field="label")
    for trial in trials:
        _check_leader_moves(trial)
    return handover, place, with_follower


def receding_handovers(trials, leaders: list[SmoothedTrack]) -> list[dict]:
    """The handover ``trials`` whose leader's main motion (``leaders``' onset to arrival)
    ends farther from the follower than it starts: a reach away from the partner, as a
    recording that goes on after the exchange gives when the giver's retraction, faster than
    the reach, is the main motion (what is learned as the handover point is then where the
    hand rests). Judged on the recorded wrists at the motion's first and last samples where
    both are measured (the smoothed tracks are extrapolations beyond the measurements); a
    trial with fewer than two such samples in the motion is not judged.

    Returns
    -------
    list of dict
        ``{"trial": id, "from_m": distance at the onset, "to_m": at the arrival}`` (m).
    """
    receding = []
    for trial, leader in zip(trials, leaders, strict=True):
        span = slice(leader.onset, leader.arrival + 1)
        both = np.flatnonzero(np.isfinite(trial.leader[span]).all(axis=1)
                              & np.isfinite(trial.follower[span]).all(axis=1)) + leader.onset
        if both.size < 2:
            continue
        start, end = (float(np.linalg.norm(trial.leader[k] - trial.follower[k]))
                      for k in (both[0], both[-1]))
        if end > start:
            receding.append({"trial": trial.trial_id, "from_m": start, "to_m": end})
    return receding


def train_handover_model(trials, rng: np.random.Generator,
                         options: TrainingOptions | None = None, provenance=None,
                         progress=None, executor=None) -> tuple[HandoverModel, dict]:
    """Fit every part of the handover model; returns it and a training summary.

    Parameters
    ----------
    trials : sequence of trial records
        Both labels needed; handover trials need follower data.
    rng : numpy.random.Generator
    options : TrainingOptions, optional
    provenance : mapping, optional
        Stored in the bundle (dataset hash, seed, version, ...), with the training summary
        under ``training_summary`` and what :func:`intent.provenance.training_record` keeps
        of the trials (their fingerprints and sample rate).
    progress : callable, optional
        Called with a short label after each stage (the command prints it).
    executor : concurrent.futures.Executor, optional
        Where the independent fits run (the Kalman fit's per-track likelihoods, the BIC
        candidates, the SEDS models and the calibration folds' refits): by default one after
        another here (:class:`InlineExecutor`); a process pool spreads them over the cores.
        Every draw from ``rng`` is made here, in one fixed order, so the model is the same
        whichever executor runs the fits.

    The summary holds the wall time of every stage (s) under ``stages_s``, in order, and the
    whole training's under ``total_s``; the handover trials whose leader reaches away from
    the follower under ``receding_handovers`` (:func:`receding_handovers`).
    """
    options = options or TrainingOptions()
    if options.coupling not in COUPLING_KINDS:
        raise ValueError(f"coupling must be one of {COUPLING_KINDS}, got {options.coupling!r}")
    executor = executor or InlineExecutor()
    trials = list(trials)
    clock = _StageClock(progress)
    handover, place, with_follower = training_trials(trials)
    start = time.perf_counter()
    with clock.stage("Kalman noise model"):
        kalman_tracks = _kalman_tracks(trials)
        kalman = fit_kalman_config(kalman_tracks, map_fn=partial(
            executor.map, chunksize=max(1, len(kalman_tracks) // 8)))
    with clock.stage("filtering and RTS smoothing"):
        # One causal pass per leader track serves both the smoother and what is learned from
        # the causally filtered leader, as the live pipeline sees it.
        filtered = [filter_track(kalman, tr.t, tr.leader) for tr in trials]
        smoothed = [_smoothed(kalman, tr.t, track)
                    for tr, track in zip(trials, filtered, strict=True)]
        follower_tracks = smooth_trials(kalman, with_follower, "follower")
    by_id = {tr.trial_id: s for tr, s in zip(trials, smoothed, strict=True)}
    moving_speed, onset_reference, peaks = _gate_settings(smoothed, options)
    summary = {"trials": {"handover": len(handover), "place": len(place)}, "models": {},
               "receding_handovers": receding_handovers(
                   with_follower, [by_id[tr.trial_id] for tr in with_follower])}
    # Every draw from rng, in the order of a sequential training: each DS model's K (BIC) and
    # EM start, the coupling GMM's, the calibration folds and their refits' starts. The fits
    # themselves run on the executor as soon as they are drawn.
    with clock.stage("DS models: K by BIC"):
        fits = {"leader_handover": _start_ds_fit(
                    [by_id[tr.trial_id] for tr in handover], options, rng, executor,
                    onset_reference=onset_reference, moving_speed=moving_speed),
                "leader_place": _start_ds_fit(
                    [by_id[tr.trial_id] for tr in place], options, rng, executor,
                    onset_reference=onset_reference, moving_speed=moving_speed),
                "follower": _start_ds_fit(follower_tracks, options, rng, executor)}
    handover_point = fits["leader_handover"].attractor
    # The coupling learns from the causally filtered leader, as it will see it live (the
    # smoothed one leads it by the filter's lag: 4.1 against 3.1 cm held-out RMSE on dyad07/08).
    causal = {tr.trial_id: track for tr, track in zip(trials, filtered, strict=True)}
    handover_tracks = coupling_tracks(with_follower,
                                      [causal[tr.trial_id] for tr in with_follower],
                                      follower_tracks, moving_speed)
    # The grip: where the follower's hand ends relative to the leader's, on average.
    leaders = [by_id[tr.trial_id] for tr in with_follower]
    offset = np.mean([fol.positions[fol.arrival] - lead.positions[lead.arrival]
                      for lead, fol in zip(leaders, follower_tracks, strict=True)], axis=0)
    if options.coupling == "meeting":
        phase = LeaderPhase(handover_point)
        rows = [coupling_rows(track, phase, offset) for track in handover_tracks]
        outputs = [2, 3]
    else:
        psi = ProximityHeight(handover_point)
        rows = [paper_coupling_rows(track, psi) for track in handover_tracks]
        outputs = [2, 3, 4]
    # Both couplings' data have the same rows, so their GMMs draw alike from rng and both models
    # get the same calibration, hence the same recognizer.
    data = np.vstack([track_rows[::3] for track_rows in rows])
    cstart = time.perf_counter()
    with clock.stage("coupling GMM"):
        if options.coupling_components is None:
            _, coupling_gmm, history, _ = select_n_components_bic(
                data, COUPLING_CANDIDATES, rng, reg_covar=COUPLING_REG_COVAR,
                map_fn=executor.map)
        else:
            coupling_gmm, history = fit_gmm(data, options.coupling_components, rng,
                                            reg_covar=COUPLING_REG_COVAR)
    summary["models"]["coupling"] = {
        "kind": options.coupling, "K": coupling_gmm.n_components, "samples": int(data.shape[0]),
        "log_likelihood": float(history[-1]) * data.shape[0], "max_sym_eig": None,
        "fit_s": time.perf_counter() - cstart, "offset_m": offset.tolist()}
    with clock.stage("SEDS fits"):
        folds = _start_calibration_fits(trials, options, rng, executor)
        models = {name: fit.result() for name, fit in fits.items()}
        for fold in folds:
            for fit in fold.fits.values():
                fit.result()
    (leader_h, leader_p, follower) = (models[name][0] for name in fits)
    summary["models"] = {**{name: models[name][1] for name in fits}, **summary["models"]}
    conditioner = gmr_conditioner(coupling_gmm, [0, 1], outputs)
    cds = (MeetingDS(phase, conditioner, follower, offset) if options.coupling == "meeting"
           else CoupledDS(leader_h, conditioner, follower, psi))
    fit_gain = options.gain_fitted
    with clock.stage("coupling gain"):
        gain, gain_scores = choose_coupling_gain(cds, handover_tracks,
                                                 COUPLING_GAINS if fit_gain else (cds.alpha,))
    cds = dataclasses.replace(cds, alpha=gain)
    summary["models"]["coupling"].update(
        alpha=gain, beta=cds.beta, fit_gain=fit_gain,
        training_rmse_by_alpha={f"{g:g}": rmse for g, rmse in gain_scores.items()})
    handover_reach = summary["models"]["leader_handover"]["reach_m"]
    with clock.stage("calibration on held-out subjects"):
        inflate_h, inflate_p, evidence, without, calib = _calibrate(trials, folds, options)
        recognizer, tau, replays, forced, partner, crossed = _calibrated_recognizer(
            evidence, options, moving_speed, handover_reach, without)
    gate = GateConfig(moving_speed=moving_speed,
                      rest_speed=options.rest_fraction * float(np.median(peaks)))
    summary["kalman"] = {"accel_sd": kalman.accel_sd, "measurement_sd": kalman.measurement_sd}
    summary["calibration"] = {**calib, "tau": tau, "evidence_scale": recognizer.evidence_scale,
                              "phase_edges": list(recognizer.phase_edges),
                              "phase_gains": list(recognizer.phase_gains),
                              "phase_offsets": list(recognizer.phase_offsets),
                              "held_out_replays": replays, "cross_fitted": crossed,
                              "stopping_safety": options.stopping_safety,
                              "handover_covariance_inflation": inflate_h,
                              "place_covariance_inflation": inflate_p,
                              "upper": recognizer.upper, "lower": recognizer.lower,
                              "handover_min_phase": recognizer.handover_min_phase,
                              "forced_readout": recognizer.forced_readout,
                              "held_out_forced": forced,
                              "partner_prior": recognizer.partner_prior,
                              "held_out_partner": partner,
                              "moving_speed": moving_speed}
    summary["stages_s"] = dict(clock.seconds)
    summary["total_s"] = time.perf_counter() - start
    model = HandoverModel(
        kalman=kalman,
        leader_handover=LeaderModel(leader_h, inflate_h, onset_reference,
                                    summary["models"]["leader_handover"]["reach_m"]),
        leader_place=LeaderModel(leader_p, inflate_p, onset_reference,
                                 summary["models"]["leader_place"]["reach_m"]),
        cds=cds,
        coupling_gmm=coupling_gmm, recognizer=recognizer, gate=gate,
        max_command_speed=options.max_command_speed,
        provenance={**dict(provenance or {}), **training_record(trials),
                    "training_summary": summary},
        grip_offset=None if options.coupling == "meeting" else offset)
    return model, summary

"""The follower pipeline: one pure streaming step from a wrist sample to a velocity command.

``pipeline_step(model, state, t, sample, follower_position)`` runs, in order: the Kalman filter
(:mod:`intent.kalman`), both leader likelihoods and the SPRT (:mod:`intent.recognizer`), the gate
(:mod:`intent.gate`; a handover decision engages it only while the hand is nearer the handover
point than where its movement began), the model's coupling (:mod:`dynamics.couplings`), computed
every step for tracing: the meeting coupling's desired follower position ``x_F0 + lambda c + mu |c|
u_c`` on the line ``c = x_L + delta - x_F0``, with ``[lambda, mu] = E[lambda, mu | Psi]`` and
``x_F0`` where the follower's hand was when the leader's movement began, or the paper's ``E[x_F |
Psi]`` with ``Psi = [proximity, height]`` about the handover point; and, only while the gate is
engaged and the wrist was measured within :data:`COMMAND_FRESH_S`, the follower DS ``xd_F = alpha
f_F(beta (x_F - x_F^d))``, bounded to ``max_command_speed`` (over a longer occlusion the command is
zero: the follower holds while the filter coasts, and the gate lets go after its stream timeout).
It returns the new state and a frozen :class:`StepRecord` of every intermediate value. Evidence is
added only for samples the filter accepted while the hand moves. With a model that adapts to its
partner (``recognizer.partner_prior``), each movement that comes to rest away from where it began
(where the recognizer ends its test) is counted into the partner's statistics, labelled by where it
stopped (:mod:`intent.partner`), and the next movements' evidence is shifted by them; the state
keeps them for the session (a stream whose clock goes back starts a new one).
:func:`run_trial` runs the same step over a recorded trial and integrates the follower's hand
with the commands.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from dynamics.cds import slave_command
from dynamics.couplings import coupling_desired_one

from .bundle import HandoverModel
from .gate import MAX_MOVING_SPEED_M_S, GateState, gate_initial_state, gate_step
from .kalman import KalmanState, kalman_initial_state, kalman_step
from .partner import PartnerState, end_point_label, partner_initial_state, partner_update
from .recognizer import (
    RecognizerState,
    forced_decision,
    leader_log_likelihood,
    phase_bin,
    recognizer_initial_state,
    recognizer_step,
    travelled_fraction,
)

__all__ = ["PipelineState", "StepRecord", "pipeline_initial_state", "pipeline_step",
           "TrialRun", "run_trial", "RECORD_FIELDS", "COMMAND_FRESH_S"]

_NAN3 = np.full(3, np.nan)
_NAN3.setflags(write=False)
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_ACCEPTED = ("init", "update", "reinit", "reset")
#: The longest (s, stream time) the follower is commanded past the last measured wrist: six
#: samples at 120 Hz. Beyond it the command is zero (the follower holds) until a measurement
#: comes back, instead of driving toward the filter's coasting prediction of the hand.
COMMAND_FRESH_S = 0.05


@dataclass(frozen=True, eq=False)
class PipelineState:
    """Explicit streaming state: the filter's, the recognizer's, the gate's, the time (s) of the
    last accepted measurement (NaN before the first), where the follower's hand was when the
    leader's movement began (m; NaN before the first step) and the partner's statistics
    (:mod:`intent.partner`; empty unless the model adapts)."""

    kalman: KalmanState
    recognizer: RecognizerState
    gate: GateState
    last_measurement_t: float = float("nan")
    follower_start: np.ndarray = field(default_factory=lambda: _NAN3)
    partner: PartnerState = field(default_factory=partner_initial_state)


def pipeline_initial_state() -> PipelineState:
    return PipelineState(kalman_initial_state(), recognizer_initial_state(), gate_initial_state())


@dataclass(frozen=True, eq=False)
class StepRecord:
    """Every intermediate value of one step (m, m/s, nats; NaN where it does not apply).

    Attributes
    ----------
    t : float
    raw : ndarray (3,)            the sample as received (NaN when missing)
    position, velocity : (3,)     filtered leader state
    kalman_event : str            init / update / predict / outlier / reinit / reset /
                                  duplicate / restart (intent.kalman.EVENTS)
    innovation : (3,)             measurement minus prediction
    mahalanobis2 : float          squared Mahalanobis distance of the innovation
    log_lik_handover, log_lik_place : float   per-sample log p(v | x') under each leader DS
                                  (x' in the onset frame, recognizer.onset_frame)
    reach_phase : float           travelled part w_h of the handover reach (selects the
                                  evidence calibration, recognizer.calibrated_evidence)
    llr_increment, llr : float    evidence added this step, accumulated evidence S
    llr_total : float             the same evidence summed without S's bounds, L
    decision : str                undecided / handover / place
    forced : str                  handover / place: the decision if forced now, read as the
                                  model's forced_readout (recognizer.forced_decision)
    gate_phase : str              idle / observing / handover / place
    engaged : bool
    evidence_shift : float        the partner's shift c_j of this sample's bin (nats, 0 without)
    partner_movements : int       the partner's movements counted so far
    psi : (2,)                    coupling inputs: [progress, speed] of the leader's reach
                                  (meeting) or [proximity, height] of its hand (paper)
    desired : (3,)                x_F^d of the coupling
    command : (3,)                follower velocity command (m/s; zero unless engaged with
                                  the wrist measured within COMMAND_FRESH_S)
    """

    t: float
    raw: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    kalman_event: str
    innovation: np.ndarray
    mahalanobis2: float
    log_lik_handover: float
    log_lik_place: float
    reach_phase: float
    llr_increment: float
    llr: float
    llr_total: float
    decision: str
    forced: str
    gate_phase: str
    engaged: bool
    evidence_shift: float
    partner_movements: int
    psi: np.ndarray
    desired: np.ndarray
    command: np.ndarray


RECORD_FIELDS = tuple(StepRecord.__dataclass_fields__)


def _came_to_rest(model: HandoverModel, gate: GateState, position, speed: float) -> bool:
    """Whether the movement has come to rest away from where it began, as the recognizer ends
    its test: slower than the gate's ``rest_speed`` further than ``rest_radius_m`` from its
    origin (the reach is over)."""
    return (gate.phase != "idle" and speed < model.gate.rest_speed
            and bool(np.linalg.norm(position - gate.origin) > model.gate.rest_radius_m))


def _could_move(state: PipelineState, kalman: KalmanState, t: float) -> bool:
    """Whether a hand could have moved from the filter's previous position to its new one in
    the time since the last accepted measurement, at the fastest a gate counts as moving
    (:data:`intent.gate.MAX_MOVING_SPEED_M_S`)."""
    if not state.kalman.initialised or not np.isfinite(state.last_measurement_t):
        return True
    jump = float(np.linalg.norm(kalman.position() - state.kalman.position()))
    return jump <= MAX_MOVING_SPEED_M_S * (t - state.last_measurement_t)


def pipeline_step(model: HandoverModel, state: PipelineState, t: float, sample,
                  follower_position) -> tuple[PipelineState, StepRecord]:
    """Advance the follower pipeline to time ``t`` (s).

    Parameters
    ----------
    sample : array_like (3,) or None
        The streamed leader wrist position (m), or None / NaN for a missing sample.
    follower_position : array_like (3,)
        The follower's (robot's) current hand position (m), world frame.
    """
    raw = _NAN3 if sample is None else np.asarray(sample, dtype=float)
    follower = np.asarray(follower_position, dtype=float)
    kalman, kout = kalman_step(model.kalman, state.kalman, t, None if sample is None else raw)
    if kout.event == "restart":
        # The sender's clock went back (or stood still): nothing timed on the old clock can be
        # trusted, so the movement, its evidence and the engagement end here.
        state = PipelineState(state.kalman, recognizer_initial_state(), gate_initial_state())
    elif kout.event == "reinit" and not _could_move(state, kalman, t):
        # The filter re-initialised further from where it was than a hand moves in the time
        # (another marker, a stretch in millimetres): where the movement began, and its
        # evidence, were another hand's.
        state = PipelineState(state.kalman, recognizer_initial_state(), gate_initial_state(),
                              state.last_measurement_t, state.follower_start, state.partner)
    # The follower's hand when the movement began: wherever it is while the gate is idle.
    follower_start = follower if state.gate.phase == "idle" else state.follower_start
    accepted = kout.event in _ACCEPTED or (kout.event == "restart" and kalman.initialised)
    last_t = t if accepted else state.last_measurement_t
    innovation = _NAN3 if kout.innovation is None else kout.innovation
    if not kalman.initialised:
        record = StepRecord(t, raw, _NAN3, _NAN3, kout.event, innovation, kout.mahalanobis2,
                            np.nan, np.nan, np.nan, 0.0, 0.0, 0.0, "undecided", "place",
                            "idle", False, 0.0, state.partner.movements,
                            np.full(2, np.nan), _NAN3, _ZERO3)
        return PipelineState(kalman, recognizer_initial_state(), gate_initial_state(),
                             last_t, follower_start, state.partner), record
    position, velocity = kalman.position(), kalman.velocity()
    speed = float(np.linalg.norm(velocity))
    # Where this movement began: the gate's origin, or here if the movement starts now.
    origin = state.gate.origin if state.gate.phase != "idle" else position
    ll_h = leader_log_likelihood(model.leader_handover, position, velocity, origin)
    ll_p = leader_log_likelihood(model.leader_place, position, velocity, origin)
    moving = (kout.event == "update" and speed > model.recognizer.moving_speed
              and not state.gate.settled)
    # The movement has ended once the observed hand is still again away from where it began:
    # truncate the test there.
    arrived = (state.gate.phase == "observing" and speed < model.gate.rest_speed
               and np.linalg.norm(position - state.gate.origin) > model.gate.rest_radius_m)
    phase = float(travelled_fraction(position, origin, model.recognizer.phase_reach_m))
    partner, prior = state.partner, model.recognizer.partner_prior
    shifts = partner.shifts if prior is not None else ()
    recognizer, increment = recognizer_step(model.recognizer, state.recognizer, ll_h, ll_p,
                                            moving, phase, truncate=arrived, shifts=shifts)
    # The time since the last measurement before this sample: a stream silent for longer than
    # the gate's timeout (no samples at all, not missing ones) lets the gate go when it comes
    # back, as missing samples do, instead of its first sample resuming the old engagement.
    before = state.last_measurement_t
    time_since = t - before if np.isfinite(before) else np.inf
    # Engaged only while the hand is nearer the handover point than where the movement began
    # (the meeting coupling's progress is positive): a hand drawn back is handing nothing over.
    handover_point = model.handover_point
    approaching = bool(np.linalg.norm(position - handover_point)
                       < np.linalg.norm(origin - handover_point))
    gate, reset = gate_step(model.gate, state.gate, t, position, speed, recognizer.decision,
                            time_since, approaching)
    if (prior is not None and recognizer.n_evidence and not recognizer.partner_counted
            and _came_to_rest(model, gate, position, speed)):
        partner = partner_update(partner, end_point_label(position, handover_point,
                                                          model.place_point),
                                 recognizer.bin_means(), prior)
        recognizer = dataclasses.replace(recognizer, partner_counted=True)
    if reset or gate.phase == "idle":
        recognizer = recognizer_initial_state()
    psi, desired = coupling_desired_one(model.cds, position, velocity,
                                        gate.origin if gate.phase != "idle" else position,
                                        follower_start)
    # ``last_t`` is this sample's time if it was measured: NaN (never measured) is not fresh.
    if gate.engaged and t - last_t <= COMMAND_FRESH_S:
        command = slave_command(model.cds, follower, desired)
        norm = float(np.linalg.norm(command))
        if not np.isfinite(norm):
            command = _ZERO3
        elif norm > model.max_command_speed:
            command = command * (model.max_command_speed / norm)
    else:
        command = _ZERO3
    record = StepRecord(t, raw, position, velocity, kout.event, innovation, kout.mahalanobis2,
                        ll_h, ll_p, phase, increment, recognizer.llr, recognizer.total,
                        recognizer.decision,
                        forced_decision(recognizer, model.recognizer.forced_readout),
                        gate.phase, gate.engaged,
                        shifts[phase_bin(model.recognizer, phase)] if shifts else 0.0,
                        partner.movements, psi, desired, command)
    return PipelineState(kalman, recognizer, gate, last_t, follower_start, partner), record


@dataclass(frozen=True, eq=False)
class TrialRun:
    """The pipeline over one trial: ``records`` (one per sample), the follower's hand
    integrated with the commands (``follower (n, 3)`` m; None when no start was given) and the
    partner's statistics at its end (:mod:`intent.partner`)."""

    records: tuple
    follower: np.ndarray | None
    partner: PartnerState = field(default_factory=partner_initial_state)

    def column(self, name: str) -> np.ndarray:
        """One record field stacked over the trial, e.g. ``column("llr")`` -> ``(n,)``."""
        return np.array([getattr(r, name) for r in self.records])


def run_trial(model: HandoverModel, t, leader, follower_start=None,
              partner: PartnerState | None = None) -> TrialRun:
    """Stream a recorded leader track ``t (n,)``, ``leader (n, 3)`` through the pipeline.

    With ``follower_start (3,)`` the follower's hand starts there and moves by explicit Euler
    with each step's command over the time to the next sample, at most
    :data:`COMMAND_FRESH_S` (a perfect velocity-controlled hand); otherwise the follower is
    held at the handover DS's attractor and not integrated.
    ``partner``: what the session has learnt of this partner before the trial (the previous
    trial's ``TrialRun.partner``; none by default).
    """
    t = np.asarray(t, dtype=float)
    leader = np.asarray(leader, dtype=float)
    state = pipeline_initial_state()
    if partner is not None:
        state = dataclasses.replace(state, partner=partner)
    x_f = (np.array(follower_start, dtype=float) if follower_start is not None
           else np.array(model.cds.slave.attractor))
    follower = np.empty((t.size, 3)) if follower_start is not None else None
    records = []
    for i in range(t.size):
        sample = leader[i] if np.all(np.isfinite(leader[i])) else None
        state, record = pipeline_step(model, state, t[i], sample, x_f)
        records.append(record)
        if follower is not None:
            follower[i] = x_f
            if i + 1 < t.size and t[i + 1] > t[i]:
                # A command lasts COMMAND_FRESH_S at most: over a gap with no samples (a
                # recording of a stream that went silent) the hand holds, as live.
                x_f = x_f + min(t[i + 1] - t[i], COMMAND_FRESH_S) * record.command
    return TrialRun(tuple(records), follower, state.partner)

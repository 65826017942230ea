"""The checks of the robustness properties (issue 14), as plain functions: stream a leader
stream through the pipeline (an ideal velocity-controlled hand) or through the arm controller
on the kinematic stand-in, asserting at every step what must always hold. Shared by
``test_robustness.py`` and ``robustness_envelope.py``."""

from __future__ import annotations

import numpy as np

from intent.pipeline import pipeline_initial_state, pipeline_step

#: The gate's legal transitions (intent.gate's diagram): a decision may flip either way
#: (the hysteresis), a hand no longer approaching the handover point disengages, and any
#: phase may end in idle (a reset or a lost stream).
LEGAL = {"idle": {"idle", "observing"},
         "observing": {"observing", "handover", "place", "idle"},
         "handover": {"handover", "observing", "place", "idle"},
         "place": {"place", "handover", "observing", "idle"}}
#: The ideal hand integrates a command over at most this long (s): a sender's clock jumping
#: forward does not move a robot, which runs on its own clock.
MAX_INTEGRATION_S = 0.1


def check_covariance(kalman) -> None:
    """The filter's covariance: finite, exactly symmetric, positive definite (per axis; the
    9 x 9 covariance is ``kron(P_axis, I_3)``)."""
    if not kalman.initialised:
        return
    P = np.asarray(kalman.P_axis)
    assert np.all(np.isfinite(P)), P
    assert np.array_equal(P, P.T), P
    assert np.linalg.eigvalsh(P)[0] > 0.0, np.linalg.eigvalsh(P)


def check_step(model, previous_phase: str, record) -> None:
    """One step's record: a finite command within the model's bound, zero unless engaged; a
    legal gate transition (a restart or re-initialisation of the filter ends any phase
    first)."""
    command = record.command
    assert command.shape == (3,) and np.all(np.isfinite(command)), command
    assert np.linalg.norm(command) <= model.max_command_speed * (1 + 1e-12), command
    if not record.engaged:
        assert np.all(command == 0.0), command
    assert record.engaged == (record.gate_phase == "handover")
    # A restart, or a re-initialisation further than a hand moves, ends the phase first.
    before = ("idle" if record.kalman_event in ("restart", "reinit") and
              record.gate_phase in ("idle", "observing") else previous_phase)
    assert record.gate_phase in LEGAL[before], (previous_phase, record.gate_phase,
                                                record.kalman_event)
    assert record.decision in ("undecided", "handover", "place")


def run_checked(model, t, samples, follower_start):
    """Stream ``t (n,)``, ``samples (n, 3)`` (NaN: missing) through the pipeline with every
    check; the follower's hand integrates each command until the next sample (at most
    :data:`MAX_INTEGRATION_S`). Returns ``(records, follower (n, 3))``."""
    state = pipeline_initial_state()
    x_f = np.array(follower_start, dtype=float)
    follower = np.empty((len(t), 3))
    records, phase = [], "idle"
    for k in range(len(t)):
        sample = samples[k] if np.all(np.isfinite(samples[k])) else None
        state, record = pipeline_step(model, state, t[k], sample, x_f)
        check_step(model, phase, record)
        check_covariance(state.kalman)
        phase = record.gate_phase
        records.append(record)
        follower[k] = x_f
        if k + 1 < len(t):
            x_f = x_f + min(max(t[k + 1] - t[k], 0.0), MAX_INTEGRATION_S) * record.command
    return records, follower


def drive_arm(model, kit, config, t, samples):
    """Stream through the pipeline and the arm controller on the kinematic stand-in (no
    physics): control ticks at ``config.control_hz`` on the robot's own clock (advancing by
    the time to the next sample, at most :data:`MAX_INTEGRATION_S`); engaged, the coupling's
    command drives the hand target, else it goes back to rest. Asserts at every tick: joint
    targets within the joint limits and moving at most ``max_joint_speed_rad_s``; the hand
    target finite and within the clearance (plus the IK's tolerance) of the hand; engaged or
    going back to rest, wherever a wrist is perceived, neither the hand point, the fingertips
    nor the hand's shape moved into its clearance around it, nor deeper into it. Returns the
    number of ticks engaged."""
    from sim.robot.controller import CLEARANCE_MARGIN_M, ArmController

    controller = ArmController(config, kit.calibration, kit.workspace, kit.ik)
    lower, upper = kit.ik.lower, kit.ik.upper
    tick = 1.0 / config.control_hz
    joint_step = config.max_joint_speed_rad_s * tick * (1 + 1e-9)
    reach = config.person_clearance_m + CLEARANCE_MARGIN_M + config.reach_tolerance_m + 1e-6
    state = pipeline_initial_state()
    phase, clock, next_tick, engaged_ticks = "idle", 0.0, 0.0, 0
    for k in range(len(t)):
        sample = samples[k] if np.all(np.isfinite(samples[k])) else None
        state, record = pipeline_step(model, state, t[k], sample, controller.target)
        check_step(model, phase, record)
        phase = record.gate_phase
        clock += (min(max(t[k + 1] - t[k], 0.0), MAX_INTEGRATION_S) if k + 1 < len(t)
                  else tick)
        while next_tick <= clock:
            next_tick += tick
            q_before = controller.q.copy()
            wrist = record.position
            perceived = bool(np.all(np.isfinite(wrist)))
            if perceived:
                floor = np.minimum(controller.clearances_m, hand_clearances(
                    kit.ik, kit.calibration, q_before, wrist))
            if record.engaged:
                q = controller.couple(record.command, wrist=wrist)
                engaged_ticks += 1
            else:
                q = controller.go_to_rest(wrist)
            if perceived:
                assert np.all(hand_clearances(kit.ik, kit.calibration, q, wrist)
                              >= floor - 1e-9)
            assert np.all(np.isfinite(q)) and np.all(q >= lower) and np.all(q <= upper), q
            assert np.max(np.abs(q - q_before)) <= joint_step, q - q_before
            target = controller.target
            assert np.all(np.isfinite(target)), target
            # The hand target never runs away from the hand: it is where the arm reached
            # (within the IK's tolerance) less the clearance shift of the arm's goal.
            hand = kit.calibration.to_task(kit.ik.forward(q))
            assert np.linalg.norm(target - hand) <= reach, (target, hand)
    return engaged_ticks


def hand_clearances(ik, calibration, q, wrist) -> np.ndarray:
    """How far (m) the hand point, the fingertips and the hand's collision shape (signed;
    infinite a metre or more away) are from ``wrist (3,)`` (m, task frame) with the arm at
    ``q (7,)`` on the IK's kinematic body, ``(3,)``: what the controller keeps at least
    ``ArmController.clearances_m``."""
    ik.forward(q)
    centre = calibration.to_root(np.asarray(wrist))
    shape = ik.body.hand_shape_nearest(centre)
    return np.append(np.linalg.norm(ik.body.hand_extent() - centre, axis=1),
                     np.inf if shape is None else shape[2])


#: After a trial the person holds still this long (s; ``SceneConfig.settle_s``), the robot
#: finishing its reach.
SETTLE_S = 3.0
#: A handover completes with the ideal hand when it ends engaged within this distance (m) of
#: where the coupling meets the person's hand (the end of the recorded reach plus the grip
#: offset; the simulated robot takes hold of the object within 5 cm, ``OutcomeConfig``).
MEET_RADIUS_M = 0.03


def with_settle(t, samples, truth_end, rate_hz=120.0):
    """The stream followed by :data:`SETTLE_S` of the hand at rest at ``truth_end (3,)``
    (m), on the stream's last clock."""
    n = int(round(SETTLE_S * rate_hz))
    last = t[-1] if len(t) else 0.0
    return (np.r_[t, last + np.arange(1, n + 1) / rate_hz],
            np.vstack([samples, np.tile(truth_end, (n, 1))]))


def completes(model, trial, t, samples):
    """Whether the pipeline, with every check, driving an ideal hand from the recorded
    follower's start, completes the handover of ``trial`` on the stream ``t, samples`` (its
    leader perturbed): engaged at the end of the settling time and within
    :data:`MEET_RADIUS_M` of the meeting point."""
    finite = np.flatnonzero(np.all(np.isfinite(trial.leader), axis=1))
    truth_end = trial.leader[finite[-1]]
    start = trial.follower[np.flatnonzero(np.all(np.isfinite(trial.follower), axis=1))[0]]
    t, samples = with_settle(t, samples, truth_end)
    records, follower = run_checked(model, t, samples, start)
    meet = truth_end + model.grip_offset
    return bool(records[-1].engaged and np.linalg.norm(follower[-1] - meet) <= MEET_RADIUS_M)


def gap_in_reach(trial, gap_s, where):
    """The ``("nan", start, length)`` perturbation of a gap of ``gap_s`` seconds starting at
    ``where`` (0-1) of the leader's reach (from its onset to its arrival, as segmented)."""
    from sim.data.stats import segment_wrist

    segment = segment_wrist(trial)[0]
    duration = trial.t[-1] - trial.t[0]
    start = segment.onset_t + where * (segment.arrival_t - segment.onset_t)
    return ("nan", (start - trial.t[0]) / duration, gap_s / duration)


def engaged_fraction(model, trial) -> float:
    """Where in its reach (0 at the leader's onset, 1 at its arrival, as segmented) the
    unperturbed stream of a handover first engages the coupling (inf if it never does)."""
    from sim.data.stats import segment_wrist

    records, _ = run_checked(model, trial.t, trial.leader, model.cds.slave.attractor)
    engaged = [k for k, record in enumerate(records) if record.engaged]
    if not engaged:
        return float("inf")
    segment = segment_wrist(trial)[0]
    return float((trial.t[engaged[0]] - segment.onset_t)
                 / (segment.arrival_t - segment.onset_t))

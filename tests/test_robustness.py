"""Property-based robustness of the whole stack (issue 14): the shipped held-out trials and
motion-free streams, perturbed as a motion-capture stream can be (``_perturb``), through the
pipeline, the replay, the arm on the kinematic stand-in and, for a few examples, the PyBullet
iCub. What must hold at every step is checked by ``_robust``.

The number of examples scales with the Hypothesis profile (``conftest.py``): ``ci`` (the
default, ``make test``) or ``robustness`` (``make robustness``, ten times as many, random).
"""

from __future__ import annotations

import numpy as np
import pytest
from _perturb import (
    EXTREMES,
    HELD_OUT,
    PERTURBATIONS,
    away_stream,
    perturb,
    still_stream,
    trial_stream,
)
from _robust import completes, drive_arm, engaged_fraction, gap_in_reach, run_checked
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dynamics.errors import DataError
from sim.data.recordings import Trial

# Extreme values (1e300, the largest double) overflow inside numpy by design: what the
# properties check is that nothing non-finite comes out.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

#: Examples of the ``ci`` profile; every test asks for a share of them.
_CI_EXAMPLES = 60
_SCALE = settings().max_examples / _CI_EXAMPLES

#: The envelope the last test holds the stack to (measured by ``make robustness``, see
#: docs/errors-and-tests.md): marker noise sd up to this (m), plus one gap in the stream up to
#: this long (s) anywhere in the reach, for every held-out handover whose unperturbed stream
#: engages before ``ENVELOPE_MARGIN`` of its reach (11 of 12; dyad08_t03 engages at 77 % and
#: a gap late in its reach can leave it a placement).
ENVELOPE_NOISE_M = 0.001
ENVELOPE_GAP_S = 0.3
ENVELOPE_MARGIN = 0.6


def _examples(n_ci: int) -> int:
    return max(1, round(n_ci * _SCALE))


class _Context:
    """The model and the trials the properties stream, with a short repr (Hypothesis prints
    the arguments of every failing example, fixtures included)."""

    def __init__(self, model, trials):
        self.model, self.trials = model, trials

    def __repr__(self) -> str:
        return f"<the trained model and {len(self.trials)} held-out trials>"


@pytest.fixture(scope="module")
def ctx(trained_model, dataset):
    """The default training and the held-out dyads' trials, handovers and placements."""
    return _Context(trained_model, [trial for trial in dataset.trials
                                    if trial.subject in HELD_OUT])


def _as_trial(trial, t, samples):
    """A perturbed stream as a recording (what ``replay`` takes): samples in time order, one
    per timestamp (a file in the trial layout can hold no other)."""
    order = np.argsort(t, kind="stable")
    t, samples = t[order], samples[order]
    keep = np.r_[True, np.diff(t) > 0]
    return Trial(trial.trial_id, trial.label, trial.subject, t[keep], samples[keep])


_TRIAL = st.integers(0, 23)
_MANY = st.lists(PERTURBATIONS, max_size=4)


@settings(max_examples=_examples(40))
@given(index=_TRIAL, perturbations=_MANY)
@example(index=0, perturbations=[("nan", 0.0, 1.0)])
@example(index=3, perturbations=[("extreme", 0.4, 10, EXTREMES[0], 0)])
@example(index=5, perturbations=[("extreme", 0.4, 3, EXTREMES[0], 1),
                                 ("extreme", 0.41, 3, EXTREMES[1], 1)])
@example(index=7, perturbations=[("millimetres", 0.3, 0.5)])
@example(index=2, perturbations=[("jump", 0.5, -100.0), ("duplicates", 0.6, 20)])
@example(index=4, perturbations=[("stop", 0.3, 2.0, True), ("offset", -1e9)])
@example(index=6, perturbations=[("rate", 360.0, 0.5, 1), ("outliers", 0.5, 30, 5, -5, 5)])
def test_no_stream_breaks_the_pipeline(ctx, index, perturbations):
    """No exception; every command finite, within the model's speed bound and zero unless
    engaged; only legal gate transitions; the filter's covariance symmetric positive
    definite (``_robust.run_checked``)."""
    trial = ctx.trials[index % len(ctx.trials)]
    t, samples = perturb(trial_stream(trial), perturbations)
    run_checked(ctx.model, t, samples, ctx.model.cds.slave.attractor)


@settings(max_examples=_examples(30))
@given(index=_TRIAL, moving=st.booleans(), perturbations=_MANY)
# Shrunk failures: a hand moving straight away from the handover point engaged the default
# model (dyad07_t03's start, unperturbed; dyad07_t01's after a 0.7 s gap).
@example(index=2, moving=True, perturbations=[])
@example(index=0, moving=True, perturbations=[("nan", 0.2297, 0.2297)])
@example(index=22, moving=True, perturbations=[("nan", 0.2297, 0.2297),
                                               ("millimetres", 0.7398, 1e-38)])
# ... and one moving away whose first half came in millimetres: the filter re-initialised on
# the real hand, the gate kept the movement's origin a kilometre away and engaged.
@example(index=7, moving=True, perturbations=[("millimetres", 0.0, 0.5)])
@example(index=1, moving=False, perturbations=[("outliers", 0.3, 30, 0.0, 0.4, 0.1)])
@example(index=1, moving=True, perturbations=[("millimetres", 0.5, 1.0)])
@example(index=8, moving=False, perturbations=[("rate", 30.0, 0.5, 3), ("noise", 0.05, 1)])
# ... and a decision that flips from place to handover on a hand moving away: the gate goes
# back to observing (not engaged), a transition the table had left out (dyad08_t11's start).
@example(index=22, moving=True, perturbations=[])
def test_a_stream_with_no_motion_toward_the_handover_point_never_engages(
        ctx, index, moving, perturbations):
    """A hand at rest where a held-out movement began, or moving straight away from the
    handover point, under any perturbation: the gate never engages."""
    trial = ctx.trials[index % len(ctx.trials)]
    start = trial.leader[np.flatnonzero(np.all(np.isfinite(trial.leader), axis=1))[0]]
    stream = (away_stream(start, ctx.model.handover_point, seed=index) if moving
              else still_stream(start, seed=index))
    records, _ = run_checked(ctx.model, *perturb(stream, perturbations),
                             ctx.model.cds.slave.attractor)
    assert not any(record.engaged for record in records)


class _Kit:
    """An ArmKit with a short repr."""

    def __init__(self, kit):
        self.ik, self.workspace, self.calibration = kit.ik, kit.workspace, kit.calibration

    def __repr__(self) -> str:
        return "<the arm kit>"


@pytest.fixture(scope="module")
def arm_kit(ctx):
    from sim.robot.config import RobotConfig
    from sim.robot.embodiment import prepare_robot

    with prepare_robot(ctx.model, RobotConfig(), np.random.default_rng(0)) as kit:
        yield _Kit(kit)


@settings(max_examples=_examples(12))
@given(index=_TRIAL, perturbations=st.lists(PERTURBATIONS, max_size=3))
@example(index=0, perturbations=[])
@example(index=0, perturbations=[("outliers", 0.5, 30, 2.0, -3.0, 1.0)])
def test_the_arm_stays_within_its_limits_whatever_the_stream(ctx, arm_kit,
                                                            index, perturbations):
    """The pipeline driving the arm controller on the kinematic stand-in (``drive_arm``):
    joint targets within the joint limits and speed, the hand target finite and never away
    from the hand."""
    from sim.robot.config import RobotConfig

    trial = ctx.trials[index % len(ctx.trials)]
    drive_arm(ctx.model, arm_kit, RobotConfig(), *perturb(trial_stream(trial),
                                                              perturbations))


@settings(max_examples=_examples(12))
@given(index=_TRIAL, perturbations=_MANY)
@example(index=0, perturbations=[("noise", 0.04, 372), ("nan", 0.0, 1.0),
                                 ("extreme", 0.06, 3, 1e15, 0)])
@example(index=0, perturbations=[("extreme", 0.0, 5, EXTREMES[0], 0), ("rate", 30.0, 0.0, 0)])
def test_a_replay_of_any_recording_runs_or_is_refused_by_name(ctx, index,
                                                               perturbations):
    """``replay`` (the pipeline and an ideal hand, ``sim=False``) of a perturbed recording:
    a result with a legal decision, or, for a recording without a single leader sample (a
    shrunk failure: an IndexError), a DataError naming it."""
    from sim.replay.session import replay_trials

    trial = ctx.trials[index % len(ctx.trials)]
    recording = _as_trial(trial, *perturb(trial_stream(trial), perturbations))
    if not np.any(np.all(np.isfinite(recording.leader), axis=1)):
        with pytest.raises(DataError, match="no leader sample"):
            replay_trials(ctx.model, [recording], sim=False)
        return
    result = replay_trials(ctx.model, [recording], sim=False)
    assert result["decision"] in ("undecided", "handover", "place")


@settings(max_examples=_examples(2))
@given(index=_TRIAL, perturbations=st.lists(PERTURBATIONS, min_size=1, max_size=2))
def test_the_simulated_icub_replays_a_perturbed_recording(ctx, arm_kit,
                                                          index, perturbations):
    """A few examples through PyBullet: the replay runs and names an outcome."""
    from sim.replay.session import replay_trials
    from sim.robot.outcome import OUTCOMES

    trial = ctx.trials[index % len(ctx.trials)]
    recording = _as_trial(trial, *perturb(trial_stream(trial), perturbations))
    if not np.any(np.all(np.isfinite(recording.leader), axis=1)):
        return
    result = replay_trials(ctx.model, [recording], kit=arm_kit)
    assert result["outcome"] in OUTCOMES


@pytest.fixture(scope="module")
def completed(ctx):
    """The held-out handovers the unperturbed stream completes (all of them, measured) and
    engages before ``ENVELOPE_MARGIN`` of the reach."""
    handovers = [trial for trial in ctx.trials if trial.label == "handover"]
    done = [trial for trial in handovers if completes(ctx.model, trial, *trial_stream(trial))]
    assert len(done) == len(handovers)
    margin = [trial for trial in done if engaged_fraction(ctx.model, trial) < ENVELOPE_MARGIN]
    assert len(margin) >= len(done) - 1
    return _Context(ctx.model, margin)


@settings(max_examples=_examples(20))
@given(index=st.integers(0, 11), noise=st.floats(0.0, ENVELOPE_NOISE_M),
       gap=st.floats(0.0, ENVELOPE_GAP_S), where=st.floats(0.0, 1.0),
       seed=st.integers(0, 1000))
def test_a_completed_handover_still_completes_under_moderate_noise_and_gaps(
        completed, index, noise, gap, where, seed):
    """Within the measured envelope (marker noise sd up to ``ENVELOPE_NOISE_M``, one gap up
    to ``ENVELOPE_GAP_S`` anywhere in the reach) every held-out handover with a margin still
    completes."""
    trial = completed.trials[index % len(completed.trials)]
    perturbations = [("noise", noise, seed)] + ([gap_in_reach(trial, gap, where)] if gap
                                                else [])
    assert completes(completed.model, trial, *perturb(trial_stream(trial), perturbations))


def test_a_handover_decision_engages_only_while_the_hand_approaches():
    """The gate's rule behind the shrunk failures above: ``approaching`` false leaves a
    handover decision observing, and disengages an engaged hand."""
    from intent.gate import GateConfig, GateState, gate_step

    config = GateConfig(moving_speed=0.2, rest_speed=0.05)
    moving = GateState("observing", [0.0, 0.0, 0.0])
    state, reset = gate_step(config, moving, 1.0, [0.1, 0, 0], 0.5, "handover", 0.01, False)
    assert state.phase == "observing" and not state.engaged and not reset
    state, _ = gate_step(config, moving, 1.0, [0.1, 0, 0], 0.5, "handover", 0.01, True)
    assert state.engaged
    state, _ = gate_step(config, state, 1.1, [0.2, 0, 0], 0.5, "handover", 0.01, False)
    assert state.phase == "observing" and not state.engaged

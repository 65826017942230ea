"""dynamics.meeting: the leader's phase, the follower's fraction, and convergence to the hand."""

import numpy as np
import pytest
from _support import linear_seds
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dynamics.couplings import coupled_rollout
from dynamics.gmm import GMMParams
from dynamics.gmr import gmr_conditioner
from dynamics.meeting import (
    LeaderPhase,
    MeetingDS,
    meeting_desired,
    meeting_fractions,
    meeting_line,
    meeting_step,
)

HANDOVER = np.array([0.0, 0.0, 1.0])
OFFSET = np.array([0.0, 0.12, 0.0])
points = arrays(np.float64, 3, elements=st.floats(-0.5, 0.5))


def _meeting(fraction_mean=1.0, slope=0.0, alpha=2.0, rise=0.0, rise_slope=0.0):
    """A one-component coupling with ``E[lambda | progress, speed] = mean + slope (progress -
    0.5)`` and ``E[mu | Psi] = rise + rise_slope (progress - 0.5)``."""
    cov = np.diag([0.1, 0.1, 0.1, 0.1])
    cov[0, 2] = cov[2, 0] = slope * 0.1
    cov[0, 3] = cov[3, 0] = rise_slope * 0.1
    gmm = GMMParams(np.ones(1), np.array([[0.5, 0.3, fraction_mean, rise]]), cov[None])
    return MeetingDS(LeaderPhase(HANDOVER), gmr_conditioner(gmm, [0, 1], [2, 3]),
                     linear_seds(np.zeros(3)), OFFSET, alpha=alpha)


def test_leader_phase_is_progress_and_speed():
    origin = np.array([0.2, -0.3, 0.8])
    positions = np.stack([origin, 0.5 * (origin + HANDOVER), HANDOVER])
    velocities = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [0.0, 0.0, 0.1]])
    np.testing.assert_allclose(LeaderPhase(HANDOVER)(positions, velocities, origin),
                               [[0.0, 0.0], [0.5, 0.5], [1.0, 0.1]])


@given(points, points, st.floats(-0.2, 1.2), st.floats(-0.3, 0.3))
def test_fractions_invert_the_desired_position(leader, start, fraction, rise):
    line, length, up = meeting_line(leader, start, OFFSET)
    follower = start + fraction * line[0] + rise * length[0] * up[0]
    if length[0] > 1e-3 and np.linalg.norm(up[0]) > 0.5:
        np.testing.assert_allclose(
            meeting_fractions(leader[None], follower[None], start, OFFSET), [[fraction, rise]],
            atol=1e-9)


@given(points, points)
def test_the_rise_is_up_and_across_the_meeting_line(leader, start):
    line, length, up = meeting_line(leader, start, OFFSET)
    if length[0] > 1e-3 and abs(line[0, 2]) < 0.99 * length[0]:
        assert abs(up[0] @ line[0]) < 1e-9 * length[0]
        assert up[0, 2] > 0.0 and np.linalg.norm(up[0]) == pytest.approx(1.0)


def test_a_rising_coupling_lifts_the_desired_hand_above_the_line():
    flat, rising = _meeting(0.5), _meeting(0.5, rise=0.1)
    origin, start = np.array([0.2, -0.3, 0.8]), np.array([-0.2, 0.4, 0.8])
    leader, velocity = np.array([0.1, -0.1, 0.9]), np.array([0.3, 0.5, 0.2])
    _, low = meeting_desired(flat, leader[None], velocity[None], origin, start)
    _, high = meeting_desired(rising, leader[None], velocity[None], origin, start)
    line, length, up = meeting_line(leader, start, OFFSET)
    np.testing.assert_allclose(low[0], start + 0.5 * line[0], atol=1e-9)
    np.testing.assert_allclose(high[0] - low[0], 0.1 * length[0] * up[0], atol=1e-9)
    assert high[0, 2] > low[0, 2]


def test_batched_desired_equals_the_streaming_step(rng):
    mds = _meeting(0.6, slope=0.8, rise=0.05, rise_slope=-0.2)
    origin, start = np.array([0.2, -0.3, 0.8]), np.array([-0.2, 0.4, 0.8])
    positions = origin + rng.uniform(0, 1, (20, 1)) * (HANDOVER - origin)
    velocities = rng.normal(0, 0.3, (20, 3))
    psi, desired = meeting_desired(mds, positions, velocities, origin, start)
    for i in range(20):
        step = meeting_step(mds, positions[i], velocities[i], origin, start, start, 0.01)
        np.testing.assert_allclose(step.psi, psi[i], atol=1e-12)
        np.testing.assert_allclose(step.desired, desired[i], atol=1e-12)
    assert not np.allclose(desired[0], desired[1])


@given(points, points)
def test_the_follower_meets_the_leaders_hand_wherever_the_exchange_is(exchange, start):
    # Once the leader has stopped, lambda is 1 and mu 0, the follower converges to hand + offset.
    mds = _meeting(1.0)
    leader = HANDOVER + exchange
    t = np.arange(600) / 120.0
    still = np.broadcast_to(leader, (t.size, 3))
    path = coupled_rollout(mds, t, still, np.zeros((t.size, 3)), leader - 0.3, start)
    np.testing.assert_allclose(path[-1], leader + OFFSET, atol=1e-3)


def test_meeting_ds_checks_its_parts():
    mds = _meeting()
    with pytest.raises(ValueError, match="2 inputs to 2 outputs"):
        MeetingDS(mds.phase, gmr_conditioner(GMMParams(np.ones(1), np.zeros((1, 3)),
                                                       np.eye(3)[None]), [0, 1], [2]),
                  mds.slave, OFFSET)
    with pytest.raises(ValueError, match="alpha must be finite and in"):
        MeetingDS(mds.phase, mds.coupling, mds.slave, OFFSET, alpha=0.0)

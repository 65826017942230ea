import dataclasses

import numpy as np
import pytest
from _support import linear_seds
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics.cds import (
    CoupledDS,
    Height,
    Proximity,
    ProximityHeight,
    cds_rollout,
    cds_slave_velocity,
    cds_step,
)
from dynamics.couplings import (
    coupled_gain_rollouts,
    coupled_rollout,
    coupling_desired_one,
    coupling_kind,
)
from dynamics.errors import ShapeError
from dynamics.gmm import GMMParams
from dynamics.gmr import gmr_conditioner, gmr_mean
from dynamics.seds import SEDSParams, stable_matrix

HANDOVER = np.array([0.4, 0.0, 0.25])


def _curved_seds(rng, attractor):
    B = rng.normal(0, 1, (3, 3, 3))
    C = rng.normal(0, 2, (3, 3, 3))
    return SEDSParams(priors=np.full(3, 1 / 3), means=rng.normal(0, 0.2, (3, 3)),
                      covariances=np.stack([0.05 * np.eye(3)] * 3), A=stable_matrix(B, C, 0.2),
                      velocity_covariances=np.stack([0.01 * np.eye(3)] * 3),
                      attractor=attractor)


def _coupling():
    """A 2-component coupling: the farther the leader, the farther back the follower waits."""
    # Joint over [proximity (m), follower x, y, z (m)].
    means = np.array([[0.0, 0.42, 0.0, 0.25], [0.4, 0.75, 0.05, 0.1]])
    cov = np.stack([np.diag([0.01, 0.001, 0.001, 0.001])] * 2)
    cov[:, 0, 1] = cov[:, 1, 0] = 0.002
    params = GMMParams(np.array([0.5, 0.5]), means, cov)
    return params, gmr_conditioner(params, [0], [1, 2, 3])


def _cds(rng=None):
    _, cond = _coupling()
    master = linear_seds(HANDOVER) if rng is None else _curved_seds(rng, HANDOVER)
    return CoupledDS(master, cond, linear_seds(np.array([0.45, 0.0, 0.25])),
                     Proximity(HANDOVER))


def test_coupling_functions():
    X = np.array([[0.4, 0.3, 0.9], [1.0, 0.0, 0.1]])
    np.testing.assert_allclose(Proximity(HANDOVER)(X), [[0.3], [0.6]])
    np.testing.assert_allclose(Height()(X), [[0.9], [0.1]])
    with pytest.raises(ShapeError, match="X"):
        Height()(np.zeros((2, 2)))


def test_proximity_height_is_read_about_the_handover_point():
    X = np.array([[0.4, 0.3, 0.9], [1.0, 0.0, 0.1]])
    np.testing.assert_allclose(ProximityHeight(HANDOVER)(X), [[0.3, 0.65], [0.6, -0.15]])


def test_both_couplings_share_one_interface(rng):
    cds = _cds()
    x = rng.normal(0.3, 0.2, 3)
    psi, desired = coupling_desired_one(cds, x, np.zeros(3), x, x)
    np.testing.assert_allclose(desired, gmr_mean(cds.coupling, cds.psi(x[None]))[0])
    assert coupling_kind(cds) == "paper"
    with pytest.raises(TypeError, match="not a coupling the handover stack runs"):
        coupling_kind(cds.slave)
    # The batched rollout of several gains is each gain's own rollout.
    t = np.arange(50) / 100.0
    leader = np.linspace([0.9, 0.1, 0.1], HANDOVER, 50)
    both = coupled_gain_rollouts(cds, t, leader, np.zeros((50, 3)), leader[0], leader[0],
                                 (1.0, 2.0))
    for alpha, rollout in zip((1.0, 2.0), both, strict=True):
        single = dataclasses.replace(cds, alpha=alpha)
        np.testing.assert_allclose(rollout, coupled_rollout(single, t, leader,
                                                            np.zeros((50, 3)), leader[0],
                                                            leader[0]), rtol=1e-12)


def test_slave_velocity_is_the_equation(rng):
    cds = _cds()
    X_m, X_s = rng.normal(0.3, 0.2, (10, 3)), rng.normal(0.5, 0.2, (10, 3))
    velocity, desired = cds_slave_velocity(cds, X_m, X_s)
    np.testing.assert_allclose(desired, gmr_mean(cds.coupling, cds.psi(X_m)))
    # Linear slave: f_s(e) = -2 e.
    np.testing.assert_allclose(velocity, -2.0 * (X_s - desired))
    step = cds_step(cds, X_m[0], X_s[0], 0.01)
    np.testing.assert_allclose(step.velocity, velocity[0], rtol=1e-12)
    np.testing.assert_allclose(step.slave_next, X_s[0] + 0.01 * velocity[0])


def test_gains_scale_speed_and_coupling(rng):
    base = _cds()
    fast = CoupledDS(base.master, base.coupling, base.slave, base.psi, alpha=2.0, beta=0.5)
    X_m, X_s = rng.normal(0.3, 0.2, (5, 3)), rng.normal(0.5, 0.2, (5, 3))
    v_base, _ = cds_slave_velocity(base, X_m, X_s)
    v_fast, _ = cds_slave_velocity(fast, X_m, X_s)
    np.testing.assert_allclose(v_fast, 2.0 * 0.5 * v_base)


@settings(max_examples=12)
@given(seed=st.integers(0, 2**32 - 1))
def test_coupled_rollouts_converge_from_any_start(seed):
    rng = np.random.default_rng(seed)
    cds = _cds(rng)
    x_master0 = HANDOVER + rng.uniform(-0.6, 0.6, 3)
    x_slave0 = rng.uniform(-1.0, 1.0, 3)
    run = cds_rollout(cds, x_slave0, dt=0.02, n_steps=1500, x_master0=x_master0)
    assert np.linalg.norm(run.master[-1] - HANDOVER) < 1e-3
    final_desired = gmr_mean(cds.coupling, cds.psi(HANDOVER[None]))[0]
    assert np.linalg.norm(run.slave[-1] - final_desired) < 1e-3
    assert np.all(np.isfinite(run.slave_velocity))


def test_rollout_can_follow_a_recorded_master(rng):
    cds = _cds()
    master = np.linspace([0.9, 0.1, 0.1], HANDOVER, 200)
    run = cds_rollout(cds, np.array([0.8, 0.0, 0.1]), 0.01, master_trajectory=master)
    np.testing.assert_array_equal(run.master, master)
    assert run.slave.shape == (200, 3)


def test_mismatched_parts_are_refused():
    _, cond = _coupling()
    with pytest.raises(ValueError, match="coupling outputs 3 dimensions, the slave DS has 2"):
        CoupledDS(linear_seds(HANDOVER), cond, linear_seds(np.zeros(2), 2), Proximity(HANDOVER))
    for gains, match in (({"alpha": 0.0}, "alpha must be finite and in"),
                         ({"alpha": np.inf}, "alpha must be finite and in"),
                         ({"beta": np.nan}, "beta must be finite and in")):
        with pytest.raises(ValueError, match=match):
            CoupledDS(linear_seds(HANDOVER), cond, linear_seds(np.zeros(3)),
                      Proximity(HANDOVER), **gains)
    with pytest.raises(ValueError, match="center must be finite"):
        Proximity(np.array([0.1, np.nan, 0.9]))
    with pytest.raises(ShapeError, match=r"psi\(x_master\)"):
        CoupledDS(linear_seds(HANDOVER), cond, linear_seds(np.zeros(3)),
                  lambda X: np.hstack([X[:, :1], X[:, :1]]))

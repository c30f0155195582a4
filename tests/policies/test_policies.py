"""Both behaviour PIs (anti-windup), the constant policy, and the draw order.

The loop features they build their columns with are tested in plants/test_loops.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.data.generate import run_generators
from hoflon_cli.data.rollout import run_episodes
from hoflon_cli.errors import PlantError
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.loops import bound_hold_mask
from hoflon_cli.plants.paper import PAPER_PI
from hoflon_cli.plants.poly import POLY_PI
from hoflon_cli.policies import AfterBehaviourDraws, ConstantPolicy, PIPolicy, Policy

POLY_BASE_GAINS = (2.08, 1.6e-4, 0.024, 7.6e-5)
"""The CSTR's base gains (Kp_P, Ki_P, Kp_T, Ki_T), pinned (docs/method.md §2.3)."""
PAPER_BASE_KP = (1.5, 0.1, 0.05, 0.1)
PAPER_BASE_KI = (0.25, 0.05, 0.05, 0.01)
"""The paper machine's base gains, pinned (docs/method.md §3.3)."""


def _poly_obs(p: float, t: float) -> np.ndarray:
    return np.array([[5.0, 0.1, 1e-8, p, t]])


def test_the_pinned_base_gains_are_the_definitions():
    assert POLY.behaviour is POLY_PI and PAPER.behaviour is PAPER_PI
    interleaved = [g for pair in zip(POLY_PI.kp, POLY_PI.ki, strict=True) for g in pair]
    assert tuple(interleaved) == POLY_BASE_GAINS
    assert POLY_PI.gain_names == ("Kp_P", "Ki_P", "Kp_T", "Ki_T")
    assert (PAPER_PI.kp, PAPER_PI.ki) == (PAPER_BASE_KP, PAPER_BASE_KI)
    with pytest.raises(PlantError, match="has no behaviour policy"):
        PIPolicy(PlantDefinition(spec=POLY.spec, loops=POLY.loops))


# ---- poly PI -----------------------------------------------------------------------------------
def test_poly_pi_saturating_holds_only_the_saturated_loop():
    pi = PIPolicy(POLY, randomize=False)
    pi.reset([np.random.default_rng(0)])
    kp_p, ki_p, kp_t, ki_t = POLY_BASE_GAINS
    a = pi.act(_poly_obs(0.0, 1.01))  # err_P = 1 -> u_I = 2.08 -> clipped to 1
    assert a[0, 0] == 1.0
    assert a[0, 1] == pytest.approx(kp_t * -0.01 + 0.535)
    np.testing.assert_allclose(pi.features.integral, [[0.0, -0.01 * 1800]])
    # next step: int_T enters the law
    a = pi.act(_poly_obs(0.9, 1.0))  # u_I = 2.08 * 0.1 = 0.208, not saturated
    assert a[0, 0] == pytest.approx(kp_p * 0.1 + ki_p * 0.0)
    assert a[0, 1] == pytest.approx(kp_t * 0.0 + ki_t * -18.0 + 0.535)
    np.testing.assert_allclose(pi.features.integral, [[0.1 * 1800, -18.0]])
    np.testing.assert_allclose(pi.features.integrators, [[0.18, -0.018]])


def test_poly_pi_low_saturation_holds():
    pi = PIPolicy(POLY, randomize=False)
    pi.reset([np.random.default_rng(0)])
    a = pi.act(_poly_obs(1.2, 0.9))  # err_P = -0.2 -> u_I < 0; err_T = 0.1 -> u_Tc = 0.5374
    assert a[0, 0] == 0.0
    np.testing.assert_allclose(pi.features.integral, [[0.0, 180.0]])


# ---- paper PI ----------------------------------------------------------------------------------
def test_paper_pi_anti_windup_rule():
    spec = PAPER.spec
    pi = PIPolicy(PAPER, randomize=False)
    pi.reset([np.random.default_rng(0)])
    kp, ki = np.array(PAPER_BASE_KP), np.array(PAPER_BASE_KI)
    # y = 0: e = setpoint; e1 = 0.59375 -> U1 unsat = 1.5 * 0.59375 = 0.89 (no saturation)
    obs = np.zeros((1, 3))
    a = pi.act(obs)
    e = np.asarray(spec.setpoint)
    loop = e[[0, 1, 2, 0]]
    np.testing.assert_allclose(pi.features.integral[0], loop)  # nobody saturated: all advance
    np.testing.assert_allclose(a[0], np.clip([0, 0, 0, 0.5] + kp * loop + ki * loop, -1, 1))
    # second step, same error: U1 unsat = 0.89 + 0.25 * 0.59 = 1.04 > 1 with e1 > 0 -> hold int1
    a = pi.act(obs)
    u_unsat = np.array([0, 0, 0, 0.5]) + kp * loop + ki * loop
    assert u_unsat[0] > 1.0 and u_unsat[3] < 1.0
    expected_int = loop + np.where(u_unsat > 1.0, 0.0, loop)
    np.testing.assert_allclose(pi.features.integral[0], expected_int)
    assert a[0, 0] == 1.0
    # saturated high but the error now points back (e1 < 0): the integrator unwinds
    pi.features.integral[:] = [10.0, 0.0, 0.0, 0.0]
    before = pi.features.integral.copy()
    obs_over = (np.asarray(spec.setpoint) + np.array([0.2, 0.0, 0.0]))[None, :]  # e1 = -0.2
    a = pi.act(obs_over)
    assert (0.0 + kp[0] * -0.2 + ki[0] * 10.0) > 1.0
    assert pi.features.integral[0, 0] == pytest.approx(before[0, 0] - 0.2)
    assert a[0, 0] == 1.0  # 1.5 * -0.2 + 0.25 * 9.8 = 2.15 -> clipped


# ---- constant policy and protocol ---------------------------------------------------------------
def test_constant_policy_and_protocol():
    pol = ConstantPolicy(POLY, [1.0, 0.5])
    assert isinstance(pol, Policy) and isinstance(PIPolicy(PAPER), Policy)
    pol.reset([np.random.default_rng(0)] * 2)
    a = pol.act(np.tile(_poly_obs(0.5, 1.0), (2, 1)))
    np.testing.assert_array_equal(a, [[1.0, 0.5], [1.0, 0.5]])
    np.testing.assert_allclose(pol.features.integral, [[0.0, 0.0], [0.0, 0.0]])  # u_I on bound
    assert pol.params() == [{"u_I": 1.0, "u_Tc": 0.5}] * 2
    with pytest.raises(PlantError, match="outside"):
        ConstantPolicy(POLY, [1.5, 0.5])
    with pytest.raises(PlantError, match="needs 4 action values"):
        ConstantPolicy(PAPER, [0.0])


# ---- draw order (docs/method.md §2.3 / §3.3), recomputed by hand -------------------------------------------
def test_poly_draw_order():
    n_steps = 3
    traj = run_episodes(POLY, PIPolicy(POLY), run_generators(5, 2), n_steps=n_steps)
    rng = run_generators(5, 2)[1]
    multipliers = rng.uniform(0.3, 1.0, 4)
    gains = np.array(POLY_BASE_GAINS) * multipliers
    assert list(traj.policy_params[1].values()) == list(gains)
    sigma = np.array([0.02, 0.0, 0.0, 0.005, 0.0005714])
    for k in range(n_steps):
        noise = sigma * rng.standard_normal(5)
        np.testing.assert_array_equal(traj.observations[1, k], traj.states[1, k] + noise)


def test_paper_draw_order():
    n_steps = 3
    traj = run_episodes(PAPER, PIPolicy(PAPER), run_generators(9, 3), n_steps=n_steps)
    rng = run_generators(9, 3)[2]
    x0 = rng.uniform(-0.1, 0.1, 10)
    np.testing.assert_array_equal(traj.states[2, 0], x0)
    kp = [b * rng.uniform(lo, hi) for b, (lo, hi) in zip(PAPER_BASE_KP, ((0.3, 0.8), (0.5, 0.8), (0.7, 1.3), (0.9, 1.1)), strict=True)]  # fmt: skip
    ki = [b * rng.uniform(lo, hi) for b, (lo, hi) in zip(PAPER_BASE_KI, ((0.08, 0.3), (0.1, 0.8), (0.9, 1.4), (1.0, 1.1)), strict=True)]  # fmt: skip
    assert list(traj.policy_params[2].values()) == kp + ki
    from hoflon_cli.plants.paper import C_MATRIX, Y_NOMINAL

    for k in range(n_steps):
        noise = rng.uniform(0.97, 1.03, 3)
        y_phys = (Y_NOMINAL + C_MATRIX @ traj.states[2, k]) * noise
        np.testing.assert_allclose(
            traj.observations[2, k], (y_phys - Y_NOMINAL) / Y_NOMINAL, rtol=1e-12, atol=1e-15
        )


# ---- replaying the PI through loop features reproduces the logged integrators -----------------
def test_replay_reproduces_integrators_poly():
    traj = run_episodes(POLY, PIPolicy(POLY), run_generators(1, 3), n_steps=40)
    spec = traj.spec
    f = POLY.loop_features(n=3)
    for k in range(traj.n_steps):
        e = f.errors(traj.observations[:, k])
        # the controllers' rule (hold when the action sits on a bound) equals the PI's here
        f.advance(e, f.hold_mask(traj.actions[:, k]))
        np.testing.assert_array_equal(
            f.hold_mask(traj.actions[:, k]), bound_hold_mask(traj.actions[:, k], spec)
        )
        np.testing.assert_array_equal(f.last_errors, traj.errors[:, k])
        np.testing.assert_array_equal(f.integrators, traj.integrators[:, k])
    assert (traj.actions[:, :, 0] == 1.0).any()  # the case did saturate


def test_replay_reproduces_integrators_paper():
    traj = run_episodes(PAPER, PIPolicy(PAPER), run_generators(1, 3), n_steps=60)
    gains = np.array([list(g.values()) for g in traj.policy_params])
    kp, ki = gains[:, :4], gains[:, 4:]
    f = PAPER.loop_features(n=3)
    held = 0
    for k in range(traj.n_steps):
        e = f.errors(traj.observations[:, k])
        loop = f.loop_errors(e)
        u = np.array([0, 0, 0, 0.5]) + kp * loop + ki * f.integral
        hold = ((u < -1) & (loop < 0)) | ((u > 1) & (loop > 0))
        held += int(hold.sum())
        f.advance(e, hold)
        np.testing.assert_array_equal(f.integrators, traj.integrators[:, k])
    assert held > 0


# ---- a policy run on a dataset run's generator faces that run's noise ----------------------------
@pytest.mark.parametrize("plant", [POLY, PAPER], ids=lambda d: d.short)
def test_after_behaviour_draws_faces_the_logged_noise(plant):
    n_steps = 3
    logged = run_episodes(plant, PIPolicy(plant), run_generators(4, 2), n_steps=n_steps)
    action = (plant.spec.action_low + plant.spec.action_high) / 2
    wrapped = AfterBehaviourDraws(ConstantPolicy(plant, action), plant)
    assert wrapped.name == "constant" and wrapped.features is wrapped.policy.features
    replay = run_episodes(plant, wrapped, run_generators(4, 2), n_steps=n_steps)
    assert replay.policy_params == [dict(zip(plant.spec.action_names, action, strict=True))] * 2
    # same initial state and first measurement noise as the logged runs (then the actions differ)
    np.testing.assert_array_equal(replay.states[:, 0], logged.states[:, 0])
    np.testing.assert_array_equal(replay.observations[:, 0], logged.observations[:, 0])
    # without the burnt draws the first noise is another one
    unwrapped = run_episodes(plant, ConstantPolicy(plant, action), run_generators(4, 2), n_steps=1)
    assert not np.array_equal(unwrapped.observations[:, 0], logged.observations[:, 0])

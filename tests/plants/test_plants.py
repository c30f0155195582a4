"""Plant specs and the registry, and physics checks of both plants.

The plant contract (the checker run over every plant) is in test_check_plant.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hoflon_cli.errors import PlantError
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants import paper as paper_mod
from hoflon_cli.plants import poly as poly_mod
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.poly import PolyParams
from hoflon_cli.plants.registry import REGISTRY, PlantRegistry, get_plant, plant_names


# ---- specs and registry ------------------------------------------------------------------------
def test_registry_names_and_unknown_plant():
    assert plant_names() == ("poly", "paper")
    assert get_plant("polymerization-cstr") is get_plant("poly") is POLY
    assert get_plant(" POLY ") is POLY  # names are stripped and case-insensitive
    assert get_plant("paper-machine").short == "paper" and get_plant(PAPER) is PAPER
    assert [d.id for d in REGISTRY] == ["polymerization-cstr", "paper-machine"]
    assert "poly" in REGISTRY and "cstr" not in REGISTRY and REGISTRY.find("cstr") is None
    with pytest.raises(PlantError, match=r"unknown plant 'cstr' \(known: poly, paper\)"):
        get_plant("cstr")
    with pytest.raises(PlantError, match="unknown parameter 'uaa'"):
        get_plant("poly").make_simulator(uaa=1.0)


def test_registry_register_and_unregister():
    registry = PlantRegistry()
    registry.register(POLY)
    twin = PlantDefinition(spec=dataclasses.replace(POLY.spec, id="poly-twin"), loops=POLY.loops)
    with pytest.raises(PlantError, match="plant name 'poly' is already taken by plant "):
        registry.register(twin)  # its short name is still "poly"
    renamed = dataclasses.replace(twin, spec=dataclasses.replace(twin.spec, short="twin"))
    registry.register(renamed)
    assert registry.get("twin") is renamed and registry.short_names() == ("poly", "twin")
    registry.unregister("poly-twin")
    registry.unregister("no-such-plant")  # ignored
    assert registry.find("twin") is None and registry.short_names() == ("poly",)
    assert plant_names() == ("poly", "paper")  # the process registry is untouched


def test_signal_scaling_examples():
    poly, paper = POLY.spec, PAPER.spec
    assert poly.signal("P").to_physical(1.0) == 100.0
    assert poly.signal("T").to_physical(1.0) == 350.0
    assert poly.signal("u_I").to_physical(1.0) == 2.5
    assert poly.signal("u_Tc").physical_low == 280.0 and poly.signal("u_Tc").physical_high == 400.0
    assert paper.signal("U1").physical_low == 300.0 and paper.signal("U1").physical_high == 600.0
    assert paper.signal("U4").to_physical(0.5) == 950.0
    assert paper.signal("Y1").to_physical(paper.setpoint[0]) == pytest.approx(102.0)
    assert paper.signal("Y2").to_scaled(17.0) == pytest.approx(1.428571, abs=1e-6)
    assert float(paper.signal("U2").to_scaled(100.0)) == 0.0
    with pytest.raises(PlantError, match="no signal 'X'"):
        poly.signal("X")


def test_spec_columns_and_features():
    poly, paper = POLY.spec, PAPER.spec
    assert poly.columns == (
        "run_id", "step", "time_min", "M", "I", "R", "P", "T", "err_P", "err_T",
        "int_err_P", "int_err_T", "u_I", "u_Tc", "reward",
    )  # fmt: skip
    assert len(poly.critic_features) == 11 and len(poly.aae_features) == 9
    assert poly.state_features == poly.critic_features[:9]
    assert len(paper.critic_features) == 14 and paper.state_features == paper.critic_features[:10]
    assert paper.columns[9] == "err_metric"
    assert float(poly.time_min(0)) == 30.0 and float(paper.time_min(1)) == 1.0
    assert paper.to_dict()["actions"][0]["offset"] == 450.0
    np.testing.assert_array_equal(paper.action_low, -np.ones(4))


# ---- polymerization CSTR physics -----------------------------------------------------------------
def _random_states(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([100.0, 0.0, 0.0, 0.0, 320.0])
    hi = np.array([600.0, 15.0, 5e-6, 200.0, 380.0])
    return rng.uniform(lo, hi, size=(n, 5)).T  # (5, n)


def test_poly_no_reaction_steady_state_monomer_is_stationary():
    p = PolyParams()
    x0 = poly_mod.initial_state(p) * poly_mod.STATE_SCALE
    assert x0[0] == pytest.approx(555.5556, abs=1e-4)
    dx = poly_mod.rhs(0.0, x0, np.array([0.0, 330.0]), p)
    assert abs(dx[0]) < 1e-15 and dx[1] == 0.0 and dx[2] == 0.0 and dx[3] == 0.0
    xs = poly_mod.initial_state(p)[None, :]
    out = poly_mod.integrate_interval(xs, np.array([[0.0, 0.5]]), p)
    assert out[0, 0] == pytest.approx(xs[0, 0], rel=1e-12)
    assert out[0, 1] == 0.0 and out[0, 2] == 0.0 and out[0, 3] == 0.0


def test_poly_monomer_plus_polymer_obey_dilution_balance():
    p = PolyParams()
    x = _random_states(50)
    u = np.stack([np.linspace(0.0, 2.5, 50), np.linspace(280.0, 400.0, 50)])
    dx = poly_mod.rhs(0.0, x, u, p)
    dil = (u[0] + p.monomer_feed + p.solvent_feed) / (p.density * 3600.0) / p.volume
    expected = p.monomer_feed / (3600.0 * p.volume) - dil * (x[0] + x[3])
    np.testing.assert_allclose(dx[0] + dx[3], expected, rtol=1e-9, atol=1e-15)


def test_poly_temperature_without_reaction_follows_energy_balance():
    # No initiator and no radicals: T relaxes exponentially to the energy-balance steady state.
    p = PolyParams()
    t_c = 300.0
    flow = (p.monomer_feed + p.solvent_feed) / (p.density * 3600.0)
    rho_cp = p.density * p.heat_capacity
    t_ss = (p.ua * t_c + rho_cp * flow * p.feed_temperature) / (p.ua + rho_cp * flow)
    tau = rho_cp * p.volume / (p.ua + rho_cp * flow)
    xs = poly_mod.initial_state(p)[None, :]
    action = np.array([[0.0, (t_c - 280.0) / 120.0]])
    expected = t_ss + (350.0 - t_ss) * np.exp(-1800.0 / tau)
    # the BDF reference (rtol 1e-6 per step) lands ~4e-6 off the exact solution
    for integrator in ("extrapolation", "bdf"):
        q = dataclasses.replace(p, integrator=integrator)
        out = poly_mod.integrate_interval(xs, action, q)
        assert np.array_equal(xs, poly_mod.initial_state(p)[None, :])  # input not modified
        assert out[0, 4] * 350.0 == pytest.approx(
            expected, rel=1e-5 if integrator == "bdf" else 1e-7
        )
    x_long = xs
    for _ in range(30):
        x_long = poly_mod.integrate_interval(x_long, action, p)
    assert x_long[0, 4] * 350.0 == pytest.approx(t_ss, abs=1e-5)


def test_poly_analytic_jacobian_matches_finite_differences():
    p = PolyParams()
    x = _random_states(3, seed=1)
    u = np.array([[1.0, 2.0, 0.5], [300.0, 350.0, 390.0]])
    jac = poly_mod.jacobian(0.0, x, u, p)
    for j in range(5):
        step = np.zeros((5, 1))
        step[j] = 1e-6 * max(np.abs(x[j]).max(), 1e-9)
        fd = (poly_mod.rhs(0.0, x + step, u, p) - poly_mod.rhs(0.0, x - step, u, p)) / (2 * step[j])
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-12)


def _open_loop(params: PolyParams, actions: np.ndarray) -> np.ndarray:
    x = poly_mod.initial_state(params)[None, :]
    out = []
    for a in actions:
        x = poly_mod.integrate_interval(x, a[None, :], params)
        out.append(x[0])
    return np.array(out)


def test_poly_fast_integrator_agrees_with_references():
    """Extrapolation vs a tight Radau reference and vs the authors' BDF (rtol 1e-6, atol 1e-8).

    Errors are relative to each state's largest magnitude over the episode. The BDF reference
    itself is only ~1e-4 accurate here: its atol 1e-8 is of the size of the scaled radicals
    (~1e-8), so it hardly controls R, and R drives P. Hence the two thresholds.
    """
    rng = np.random.default_rng(7)
    actions = np.column_stack([rng.uniform(0.2, 1.0, 12), rng.uniform(0.45, 0.6, 12)])
    fast = _open_loop(PolyParams(), actions)
    tight = _open_loop(PolyParams(integrator="radau", ivp_rtol=1e-12, ivp_atol=1e-22), actions)
    bdf = _open_loop(PolyParams(integrator="bdf"), actions)
    scale = np.abs(tight).max(axis=0)
    err_tight = np.abs(fast - tight).max(axis=0) / scale
    err_bdf = np.abs(fast - bdf).max(axis=0) / scale
    assert np.all(err_tight[[0, 1, 3, 4]] < 1e-7), err_tight
    assert err_tight[2] < 1e-5, err_tight
    assert np.all(err_bdf < 1e-3), err_bdf


def test_poly_unknown_integrator():
    with pytest.raises(PlantError, match="unknown poly integrator 'euler'"):
        POLY.make_simulator(integrator="euler")


def test_poly_reward_by_hand():
    plant = POLY.make_simulator()
    assert plant.reward_function == POLY.reward  # the definition's is the default simulator's
    # e = 0 at k = 0: 50 * (0 + 1) + 5000 * (1 - 0) = 5050
    obs = np.array([[5.0, 0.0, 0.0, 1.0, 1.0]])
    e = plant.metric(obs)
    assert e[0] == 0.0
    assert plant.reward(e, None, np.zeros((1, 2)), None)[0] == pytest.approx(5050.0)
    # e = 0.1^2 + 0 = 0.01, e_prev = 0.02: 50 * (-0.01 + exp(-4)) + 5000 * 0.01
    obs = np.array([[5.0, 0.0, 0.0, 0.9, 1.0]])
    expected = 50 * (-0.01 + np.exp(-0.01 / 0.0025)) + 5000 * 0.01
    got = plant.reward_function(plant.metric(obs), np.array([0.02]), None)
    assert got[0] == pytest.approx(expected, rel=1e-12)
    moved = plant.reward(plant.metric(obs), np.array([0.02]), np.ones((1, 2)), np.zeros((1, 2)))
    assert moved[0] == pytest.approx(expected, rel=1e-12)  # lambda = 0: the move does not count


# ---- paper machine -------------------------------------------------------------------------------
def test_paper_matrices_checks():
    a, b, c = paper_mod.A_MATRIX, paper_mod.B_MATRIX, paper_mod.C_MATRIX
    assert a.shape == (10, 10) and b.shape == (10, 4) and c.shape == (3, 10)
    assert a[4, 4] == 0.6193
    assert max(abs(np.linalg.eigvals(a))) == pytest.approx(0.953, abs=5e-4)
    gain = c @ np.linalg.solve(np.eye(10) - a, b)
    np.testing.assert_allclose(gain[0], [0.397, -0.022, -26.3, -0.050], rtol=0.02, atol=2e-3)


def test_paper_recursion_matches_direct_formula():
    plant = PAPER.make_simulator()
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.1, 0.1, (2, 10))
    for _ in range(5):
        a = rng.uniform(-1, 1, (2, 4))
        u_phys = paper_mod.U_MIN + 0.5 * (paper_mod.U_MAX - paper_mod.U_MIN) * (a + 1)
        direct = x @ paper_mod.A_MATRIX.T + (u_phys - paper_mod.U_NOMINAL) @ paper_mod.B_MATRIX.T
        x_next = plant.transition(x, a)
        np.testing.assert_allclose(x_next, direct, rtol=1e-12, atol=1e-12)
        y = plant.state_to_observation(x_next)
        np.testing.assert_allclose(
            y, (x_next @ paper_mod.C_MATRIX.T) / paper_mod.Y_NOMINAL, atol=1e-12
        )
        x = x_next
    # nominal scaled inputs are the physical nominal inputs
    np.testing.assert_allclose(
        paper_mod.U_MIN
        + 0.5 * (paper_mod.U_MAX - paper_mod.U_MIN) * (paper_mod.U_NOMINAL_SCALED + 1),
        paper_mod.U_NOMINAL,
    )


def test_paper_reward_by_hand():
    plant = PAPER.make_simulator()
    assert plant.reward_function == PAPER.reward
    m = np.array([0.04])
    r0 = plant.reward(m, None, np.zeros((1, 4)), None)
    assert r0[0] == pytest.approx(10 * (-0.04 + np.exp(-1.0)))  # no progress term at k = 0
    r1 = plant.reward(m, np.array([0.05]), np.zeros((1, 4)), np.zeros((1, 4)))
    assert r1[0] == pytest.approx(10 * (-0.04 + np.exp(-1.0)) + 0.01)
    setpoint = np.asarray(plant.spec.setpoint)
    obs = (setpoint - np.array([0.1, -0.2, 0.0]))[None, :]
    assert plant.metric(obs)[0] == pytest.approx(0.05)

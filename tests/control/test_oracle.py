"""The true-model oracle: its plans against brute force, bounds, determinism, CLI and report.

Brute force: on a short window the oracle's plan, scored with the plant's own simulator and
reward, must reach (or beat) the best plan of a coarse action grid scored the same way.
"""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.oracle import (
    CollocationPlanner,
    OracleConfig,
    OracleController,
    ShootingPlanner,
    make_planner,
    plan_value,
    solver_name,
    window_length,
)
from hoflon_cli.control.planners import MOVE_LIMIT_WEIGHT, _blocks
from hoflon_cli.data.rollout import run_episodes
from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.evaluate.closed_loop import evaluate
from hoflon_cli.jobs.report import report as build_report
from hoflon_cli.plants import PAPER as PAPER_PLANT
from hoflon_cli.plants import POLY as POLY_PLANT
from hoflon_cli.plants.registry import get_plant
from hoflon_cli.policies.pi import PIPolicy
from hoflon_cli.report.tables import FRACTION_OF_ORACLE, add_oracle_fractions, comparison_cells
from hoflon_cli.store import ArtifactStore

POLY, PAPER = POLY_PLANT.spec, PAPER_PLANT.spec
# the first actions of a poly oracle episode: after them the reactor is near the set-point
POLY_APPROACH = [[0.29, 1.0], [1.0, 1.0], [1.0, 0.10], [1.0, 0.18], [1.0, 0.62]]


def grid_plans(spec, n_window: int, points: int) -> np.ndarray:
    """(c, n_window, n_act): every window whose actions lie on an evenly spaced grid."""
    axes = [
        np.linspace(lo, hi, points)
        for lo, hi in zip(spec.action_low, spec.action_high, strict=True)
    ]
    per_step = np.array(list(itertools.product(*axes)))
    combos = itertools.product(range(len(per_step)), repeat=n_window)
    return np.array([[per_step[i] for i in combo] for combo in combos])


def near_setpoint_poly_state(plant) -> np.ndarray:
    x = plant.initial_state([None])
    for a in POLY_APPROACH:
        x = plant.transition(x, np.array([a]))
    return x[0]


# ------------------------------------------------------------------------------- pure pieces


def test_window_and_blocks_by_hand() -> None:
    assert window_length(0, 250, 0) == 249  # a_249 moves no reward
    assert window_length(249, 250, 0) == 0
    assert window_length(190, 200, 16) == 9
    assert window_length(0, 200, 16) == 16
    assert _blocks(7, 2, 2).tolist() == [0, 1, 2, 2, 3, 3, 4]
    assert _blocks(3, 0, 1).tolist() == [0, 1, 2]


def test_config_tables_and_checks() -> None:
    poly = load_config(OracleConfig, POLY_PLANT, "oracle")
    assert poly.horizon > 0 and poly.free_steps > 0
    assert load_config(OracleConfig, PAPER_PLANT, "oracle").horizon == 0  # whole remaining horizon
    assert load_config(OracleConfig, POLY_PLANT, "oracle", profile="small").horizon == 4
    with pytest.raises(ConfigError):
        OracleConfig(block_steps=0)
    with pytest.raises(ConfigError):
        OracleController(POLY_PLANT, OracleConfig(initial_plan=(2.0, 0.5)))


def test_the_planner_follows_from_the_definitions_model() -> None:
    config = OracleConfig()
    paper = make_planner(PAPER_PLANT, PAPER_PLANT.make_simulator(), config)
    poly = make_planner(POLY_PLANT, POLY_PLANT.make_simulator(), config)
    assert isinstance(paper, ShootingPlanner) and isinstance(poly, CollocationPlanner)
    assert solver_name(PAPER_PLANT) == "oracle: full-horizon shooting, exact gradients + L-BFGS-B"
    assert solver_name(POLY_PLANT) == "oracle: NMPC, Radau collocation (CasADi) + IPOPT"
    without = dataclasses.replace(PAPER_PLANT, oracle_model=None)
    with pytest.raises(PlantError, match="no model for the true-model oracle"):
        OracleController(without, config)


def test_paper_gradient_is_exact_and_objective_is_the_plant_reward() -> None:
    plant = PAPER_PLANT.make_simulator(move_penalty=0.3)
    planner = make_planner(PAPER_PLANT, plant, OracleConfig(honour_limits=False))
    assert isinstance(planner, ShootingPlanner)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.1, 0.1, 10)
    n, prev = 6, np.array([0.1, -0.2, 0.0, 0.5])
    base = (planner.free[:n] @ x + planner.offset[:n]).reshape(-1)
    a = rng.uniform(-1, 1, 4 * n)
    cost, grad = planner.objective(a, base, n, plant.params.sigma, prev)
    eps = 1e-6
    numeric = np.array(
        [
            (
                planner.objective(a + eps * e, base, n, plant.params.sigma, prev)[0]
                - planner.objective(a - eps * e, base, n, plant.params.sigma, prev)[0]
            )
            / (2 * eps)
            for e in np.eye(4 * n)
        ]
    )
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-6)
    value, _ = plan_value(plant, x, a.reshape(1, n, 4), prev)
    assert value[0] == pytest.approx(-cost, rel=1e-10)


def test_paper_move_limit_penalty_has_an_exact_gradient_and_counts_only_the_excess() -> None:
    plant = PAPER_PLANT.make_simulator()
    free = make_planner(PAPER_PLANT, plant, OracleConfig(honour_limits=False))
    kept = make_planner(PAPER_PLANT, plant, OracleConfig())
    limit = kept.move_limit
    np.testing.assert_allclose(limit, [50 / 150, 20 / 100, 0.2 / 1.0, 10 / 100])
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.1, 0.1, 10)
    n, prev = 5, np.array([0.0, 0.0, 0.0, 0.5])
    base = (kept.free[:n] @ x + kept.offset[:n]).reshape(-1)
    small = np.tile(prev, (n, 1)) + 0.5 * limit * rng.uniform(-1, 1, (n, 4)).cumsum(axis=0) / n
    a = small.reshape(-1)  # every move inside its limit: no penalty at all
    assert kept.objective(a, base, n, 0.2, prev)[0] == free.objective(a, base, n, 0.2, prev)[0]
    a = rng.uniform(-1, 1, 4 * n)  # large moves: the penalty is the squared excess
    cost, grad = kept.objective(a, base, n, 0.2, prev)
    du = np.diff(np.vstack([prev, a.reshape(n, 4)]), axis=0)
    excess = np.maximum(np.abs(du) - limit, 0.0)
    assert cost - free.objective(a, base, n, 0.2, prev)[0] == pytest.approx(
        MOVE_LIMIT_WEIGHT * np.sum(excess**2), rel=1e-12
    )
    eps = 1e-7
    numeric = np.array(
        [
            (
                kept.objective(a + eps * e, base, n, 0.2, prev)[0]
                - kept.objective(a - eps * e, base, n, 0.2, prev)[0]
            )
            / (2 * eps)
            for e in np.eye(4 * n)
        ]
    )
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-2)


def test_the_paper_oracle_keeps_its_move_limits_and_the_unconstrained_one_does_not() -> None:
    from hoflon_cli.evaluate.closed_loop import evaluate

    kept = evaluate(PAPER_PLANT, OracleController(PAPER_PLANT, OracleConfig()), 2, 0, safety=True)
    free = evaluate(
        PAPER_PLANT,
        OracleController(PAPER_PLANT, OracleConfig(honour_limits=False)),
        2,
        0,
        safety=True,
    )
    assert (kept.episodes["violations"] == 0).all()
    assert (free.episodes["violations"] > 0).all()
    moves = np.abs(
        np.diff(kept.frame[["U1", "U2", "U3", "U4"]].to_numpy().reshape(2, -1, 4), axis=1)
    )
    assert (moves <= np.array([50 / 150, 0.2, 0.2, 0.1]) + 1e-12).all()


def test_poly_collocation_rhs_matches_the_plant() -> None:
    import casadi as ca

    from hoflon_cli.plants.poly import CSTRCollocation, PolyParams, rhs

    p = PolyParams()
    model = CSTRCollocation(p)
    x = np.array([500.0, 8.0, 2e-6, 40.0, 355.0])
    u = np.array([1.7, 330.0])
    scaled = np.array([u[0] / p.f_i_max, (u[1] - p.t_c_min) / (p.t_c_max - p.t_c_min)])
    symbolic = ca.vertcat(*model.physical_rhs(ca.DM(x), ca.DM(scaled), ca.exp))
    mine = np.asarray(ca.Function("f", [], [symbolic])()["o0"]).ravel()
    np.testing.assert_allclose(mine, rhs(0.0, x, u, p), rtol=1e-12)


# ------------------------------------------------------------------------ brute force checks


@pytest.mark.parametrize("near", [False, True])
def test_paper_plan_matches_brute_force_on_a_short_window(near: bool) -> None:
    plant = PAPER_PLANT.make_simulator(n_steps=3)  # window at k = 0: a_0, a_1
    x = np.random.default_rng(1).uniform(-0.1, 0.1, 10)
    if near:  # a state whose outputs sit inside the proximity bump: an interior optimum
        planner = make_planner(PAPER_PLANT, PAPER_PLANT.make_simulator(), OracleConfig())
        x = np.linalg.lstsq(planner.free[0], np.asarray(PAPER.setpoint) - planner.offset[0])[0]
    config = OracleConfig(sigma_continuation=(1.0,), honour_limits=False)
    planner = make_planner(PAPER_PLANT, plant, config)
    result = planner.plan(x, 0, None, None)
    assert result.actions.shape == (2, 4)
    assert np.all(result.actions >= -1) and np.all(result.actions <= 1)
    plans = grid_plans(PAPER, 2, 4)
    grid_values, _ = plan_value(plant, x, plans, None)
    mine, _ = plan_value(plant, x, result.actions[None], None)
    assert mine[0] == pytest.approx(result.value, rel=1e-9)
    assert mine[0] >= grid_values.max() - 1e-9


@pytest.mark.parametrize("near", [False, True])
def test_poly_plan_matches_brute_force_on_a_short_window(near: bool) -> None:
    plant = POLY_PLANT.make_simulator(n_steps=3)
    x = near_setpoint_poly_state(plant) if near else plant.initial_state([None])[0]
    prev = np.array(POLY_APPROACH[-1]) if near else None
    config = OracleConfig(
        horizon=2, free_steps=2, sigma_continuation=(0.3, 0.1), tol=1e-9, honour_limits=False
    )
    result = make_planner(POLY_PLANT, plant, config).plan(x, 0, prev, None)
    assert result.actions.shape == (2, 2)
    assert np.all(result.actions >= 0) and np.all(result.actions <= 1)
    grid_values, _ = plan_value(plant, x, grid_plans(POLY, 2, 6), prev)
    mine, _ = plan_value(plant, x, result.actions[None], prev)
    assert mine[0] == pytest.approx(result.value, rel=1e-12)
    # the collocation model differs slightly from the plant's integrator: allow 0.05 reward
    assert mine[0] >= grid_values.max() - 0.05


def test_the_poly_ceiling_bounds_the_nlp_and_costs_a_plan_that_crosses_it() -> None:
    plant = POLY_PLANT.make_simulator(n_steps=4)
    kept = make_planner(POLY_PLANT, plant, OracleConfig())
    free = make_planner(POLY_PLANT, plant, OracleConfig(honour_limits=False))
    assert kept.model.nlp_high[4] == pytest.approx((360.0 - 0.1 - 350.0) / 10.0)
    assert free.model.nlp_high[4] == 15.0
    x = plant.initial_state([None])[0]
    hot = np.tile([1.0, 1.0], (1, 4, 1))  # full initiator, hot coolant: the reactor overheats
    cool = np.tile([0.0, 0.2], (1, 4, 1))
    free_values, states = plan_value(plant, x, np.concatenate([hot, cool]), None)
    kept_values, _ = plan_value(plant, x, np.concatenate([hot, cool]), None, plant.safety)
    hot_steps = int((states[0, :, 4] * 350.0 > 360.0).sum())
    assert hot_steps > 0 and (states[1, :, 4] * 350.0 <= 360.0).all()
    assert free_values[0] - kept_values[0] == pytest.approx(1e6 * hot_steps)
    assert kept_values[1] == free_values[1]


# ----------------------------------------------------------------------- closed loop, policy


def test_oracle_needs_the_true_state() -> None:
    oracle = OracleController(PAPER_PLANT, OracleConfig())
    oracle.reset([np.random.default_rng(0)])
    with pytest.raises(PlantError, match="true plant state"):
        oracle.act(np.zeros((1, 3)))


def test_other_policies_never_get_the_true_state() -> None:
    class Spy(PIPolicy):
        def observe_state(self, x, plant):  # pragma: no cover - must not be called
            raise AssertionError("observe_state called for a policy that did not ask")

    spy = Spy(PAPER_PLANT, randomize=True)
    rngs = [np.random.default_rng(0)]
    run_episodes("paper", spy, rngs, n_steps=3)


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_closed_loop_bounds_determinism_and_batch_independence(plant: str) -> None:
    definition = get_plant(plant)
    spec = definition.spec
    config = load_config(OracleConfig, definition, "oracle", profile="small")
    first = evaluate(definition, OracleController(definition, config), 2, seed=0, n_steps=4)
    again = evaluate(definition, OracleController(definition, config), 2, seed=0, n_steps=4)
    alone = evaluate(definition, OracleController(definition, config), 1, seed=0, n_steps=4)
    actions = first.frame[list(spec.action_names)].to_numpy()
    assert np.all(actions >= spec.action_low) and np.all(actions <= spec.action_high)
    pd.testing.assert_frame_equal(first.frame, again.frame.assign(solve_ms=first.frame.solve_ms))
    ep0 = first.frame[first.frame.run_id == 0].reset_index(drop=True)
    cols = list(spec.columns)
    pd.testing.assert_frame_equal(ep0[cols], alone.frame[cols])
    assert set(first.frame["plan_source"]) <= {0, 1, 2}
    if plant == "poly":  # one deterministic start: every episode takes the same actions
        per_episode = first.frame.pivot(index="step", columns="run_id", values="u_I")
        assert (per_episode.nunique(axis=1) == 1).all()
        assert (first.frame["unique_plans"] == 1).all()


def test_the_second_chunk_of_cstr_episodes_reuses_the_first_chunks_plans(monkeypatch) -> None:
    config = load_config(OracleConfig, POLY_PLANT, "oracle", profile="small")
    fresh = evaluate(POLY_PLANT, OracleController(POLY_PLANT, config), 3, seed=0, n_steps=4)
    oracle = OracleController(POLY_PLANT, config)
    calls = []
    planner_of = oracle._planner_for

    def counting(plant):
        planner = planner_of(plant)
        if getattr(planner, "counted", False):
            return planner
        planner.counted, plan = True, planner.plan

        def counted(*args):
            calls.append(args[1])  # the step
            return plan(*args)

        monkeypatch.setattr(planner, "plan", counted)
        return planner

    monkeypatch.setattr(oracle, "_planner_for", counting)
    chunked = evaluate(POLY_PLANT, oracle, 3, seed=0, n_steps=4, chunk_size=1)
    assert calls == [0, 1, 2, 3]  # the first chunk's four plans, none after it
    cols = [c for c in fresh.frame.columns if c != "solve_ms"]
    pd.testing.assert_frame_equal(chunked.frame[cols], fresh.frame[cols])


def test_the_oracle_on_the_cstr_runs_its_episodes_on_one_worker() -> None:
    from hoflon_cli.jobs.control import _one_start

    assert _one_start(POLY_PLANT) and not _one_start(PAPER_PLANT)


# ------------------------------------------------------------------------------ CLI, report


def test_cli_oracle_rollout_and_report_fraction(store, cli) -> None:
    # the toy store's copy: a paper dataset (its best run is the historical row) and models
    common = ["--plant", "paper", "--steps", "4", "--episodes", "2", "--profile", "small"]
    for strategy in ("pi", "oracle"):
        cli(store, "control", *common, "--policy", strategy, json=True)
    store = ArtifactStore(store)
    rollouts = {a.config["strategy"]: a for a in store.list(kind="rollout", plant=PAPER.id)}
    oracle = rollouts["oracle"]
    assert oracle.config["control"]["horizon"] == 0
    assert "L-BFGS-B" in oracle.extra["solver"]
    steps = pd.read_parquet(oracle.file("steps.parquet"))
    assert len(steps) == 8 and {"solve_ms", "plan_value"} <= set(steps.columns)
    means = {
        s: pd.read_parquet(a.file("episodes.parquet"))["cumulative_reward"].mean()
        for s, a in rollouts.items()
    }
    report = build_report(store, PAPER_PLANT)
    rows = {row["strategy"]: row for row in report.summary["table"]}
    assert rows["oracle"]["label"].startswith(
        "Oracle (true model, safety limits kept; not available"
    )
    assert rows["oracle"][FRACTION_OF_ORACLE] == pytest.approx(1.0)
    assert rows["pi"][FRACTION_OF_ORACLE] == pytest.approx(means["pi"] / means["oracle"])
    best = report.summary["best_historical"]
    assert best[FRACTION_OF_ORACLE] == pytest.approx(
        best["metrics"]["cumulative_reward"] / means["oracle"]
    )
    markdown = report.artifact.file("report.md").read_text()
    assert "fraction of oracle" in markdown
    assert f"{means['pi'] / means['oracle']:.3f}" in markdown
    saved = json.loads(report.artifact.file("summary.json").read_text())
    assert saved["oracle_reward_mean"] == pytest.approx(means["oracle"])


def test_no_oracle_no_fraction_column() -> None:
    reward = {"cumulative_reward": {"mean": 5.0, "std": 1.0, "min": 4.0, "max": 6.0}}
    rows = [
        {
            "strategy": "pi",
            "label": "PI",
            "n_episodes": 2,
            "metrics": reward,
            "reward_ratio_to_best_historical": 0.5,
        }
    ]
    best = {"run_id": 0, "metrics": {c: 10.0 for c in ("cumulative_reward", "sum_abs_du")}}
    best["metrics"].update({f"rmse_{e}": 0.1 for e in PAPER.errors})
    assert add_oracle_fractions(rows, best) is None
    headers, cells = comparison_cells(PAPER, rows, best)
    assert "fraction of oracle" not in headers and all(len(c) == len(headers) for c in cells)
    rows.append(
        dict(
            rows[0],
            strategy="oracle",
            label="Oracle",
            metrics={"cumulative_reward": {"mean": 20.0, "std": 0.0, "min": 20.0, "max": 20.0}},
        )
    )
    assert add_oracle_fractions(rows, best) == 20.0
    headers, cells = comparison_cells(PAPER, rows, best)
    assert headers[-1] == "fraction of oracle"
    assert [c[-1] for c in cells] == ["0.250", "1.000", "0.500"]

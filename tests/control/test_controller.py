"""The HOFLON controller and the IQL wrapper: features, memory, schedule (stand-in models)."""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.control.config import BatchedSolverConfig, ControlConfig
from hoflon_cli.control.controller import (
    HoflonController,
    WeightSchedule,
    initial_action,
    objective_scales,
)
from hoflon_cli.control.iql_policy import IQLController
from hoflon_cli.control.objective import FeatureLayout
from hoflon_cli.data.rollout import run_episodes
from hoflon_cli.errors import ConfigError
from hoflon_cli.plants import PAPER as PAPER_PLANT
from hoflon_cli.plants import POLY as POLY_PLANT
from hoflon_cli.plants.loops import bound_hold_mask

POLY, PAPER = POLY_PLANT.spec, PAPER_PLANT.spec
SMALL = BatchedSolverConfig(global_points=8, line_steps=3, cloud_points=4, refine_rounds=2)


class RowCritic:
    """Q̂ = −Σ_j c_j·(x_j − t_j)² over the critic features (elementwise: batch-independent)."""

    def __init__(self, spec, target, weight):
        self.features = spec.critic_features
        self.target = np.asarray(target, dtype=float)
        self.weight = np.asarray(weight, dtype=float)

    def predict(self, X):
        return -np.sum(self.weight * (np.asarray(X) - self.target) ** 2, axis=1)


class RowManifold:
    """φ_lat = mean((x − centre)²) over the AAE features."""

    def __init__(self, spec):
        self.features = spec.aae_features
        self.centre = np.zeros(len(self.features))

    def reconstruction_error(self, X, space="raw"):
        return np.mean((np.asarray(X) - self.centre) ** 2, axis=1)


def _poly_controller(int_weight=1.0, batched=SMALL, **overrides):
    n = len(POLY.critic_features)
    target = np.zeros(n)
    weight = np.zeros(n)
    names = list(POLY.critic_features)
    # prefer u_I = 0.8 and u_Tc = 0.52 (a narrow optimum in u_Tc)
    target[names.index("u_I")], weight[names.index("u_I")] = 0.8, 100.0
    target[names.index("u_Tc")], weight[names.index("u_Tc")] = 0.52, 1e4
    weight[names.index("int_err_P")] = int_weight  # depends on the integrator too
    config = ControlConfig(batched=batched, initial_action=(0.7, 0.5), **overrides)
    return HoflonController(POLY_PLANT, RowCritic(POLY, target, weight), RowManifold(POLY), config)


def _rngs(n, seed=5):
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def test_controller_reused_for_a_second_episode_acts_like_a_fresh_one():
    controller = _poly_controller()
    first = run_episodes(POLY_PLANT, controller, _rngs(2), n_steps=6)
    second = run_episodes(POLY_PLANT, controller, _rngs(2), n_steps=6)
    fresh = run_episodes(POLY_PLANT, _poly_controller(), _rngs(2), n_steps=6)
    np.testing.assert_array_equal(first.actions, second.actions)
    np.testing.assert_array_equal(first.integrators, second.integrators)
    np.testing.assert_array_equal(first.actions, fresh.actions)
    assert len(controller.step_log) == 6


def test_controller_episodes_do_not_depend_on_their_batch():
    together = run_episodes(POLY_PLANT, _poly_controller(), _rngs(3), n_steps=5)
    alone = run_episodes(POLY_PLANT, _poly_controller(), _rngs(3)[1:2], n_steps=5)
    np.testing.assert_array_equal(together.actions[1], alone.actions[0])


def test_logged_row_is_the_row_the_critic_scored():
    controller = _poly_controller()  # the integrator weight makes u_I = 1 (held) win later
    traj = run_episodes(POLY_PLANT, controller, _rngs(2), n_steps=8)
    frame = traj.to_pandas()
    q = controller.objective.critic.predict(frame[list(POLY.critic_features)].to_numpy())
    logged = np.stack([step["q_hat"] for step in controller.step_log]).T.reshape(-1)
    np.testing.assert_allclose(logged, q, rtol=0, atol=1e-12)
    assert np.any(traj.actions[:, :, 0] == 1.0) and np.any(traj.actions[:, :, 0] < 1.0)
    # the rollout's integrators replay with the bound-hold rule
    features = POLY_PLANT.loop_features(2)
    for k in range(8):
        features.advance(traj.errors[:, k], bound_hold_mask(traj.actions[:, k], POLY))
        np.testing.assert_array_equal(features.integrators, traj.integrators[:, k])


def test_controller_tracks_the_stand_in_optimum_and_logs_terms():
    controller = _poly_controller(int_weight=0.0, batched=BatchedSolverConfig())
    traj = run_episodes(POLY_PLANT, controller, _rngs(1), n_steps=4)
    assert abs(traj.actions[0, -1, 0] - 0.8) < 0.01
    assert abs(traj.actions[0, -1, 1] - 0.52) < 0.001
    step = controller.step_log[-1]
    total = step["term_value"] - step["term_manifold"] - step["term_move"]
    np.testing.assert_allclose(step["objective"], total)
    assert step["solve_ms"][0] > 0


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_replaying_the_pi_dataset_reproduces_its_feature_columns(plant, toy):
    definition, frame = toy[plant].plant, toy[plant].frame  # PI datasets of the toy store
    spec = definition.spec
    n_runs, n_steps = frame["run_id"].nunique(), spec.n_steps
    features = definition.loop_features(n_runs)
    critic = FeatureLayout(spec, spec.critic_features, "critic")
    expected_rows = frame[list(spec.critic_features)].to_numpy().reshape(n_runs, n_steps, -1)
    obs = frame[list(spec.observation_names)].to_numpy().reshape(n_runs, n_steps, -1)
    act = frame[list(spec.action_names)].to_numpy().reshape(n_runs, n_steps, -1)
    ints = frame[list(spec.integrators)].to_numpy().reshape(n_runs, n_steps, -1)
    errs = frame[list(spec.errors)].to_numpy().reshape(n_runs, n_steps, -1)
    for k in range(n_steps):
        errors = features.errors(obs[:, k])
        np.testing.assert_array_equal(errors, errs[:, k])
        held = features.integrators
        # preview: the unheld update, without advancing the features
        trial = definition.loop_features(n_runs)
        trial.integral = features.integral.copy()
        trial.advance(errors)
        unheld = features.preview(errors)
        np.testing.assert_array_equal(unheld, trial.integrators)
        np.testing.assert_array_equal(features.integrators, held)
        if plant == "poly":  # the poly PI's anti-windup is exactly "held when on a bound"
            hold = bound_hold_mask(act[:, k], spec)
            np.testing.assert_array_equal(features.hold_mask(act[:, k]), hold)  # the plant's rule
            features.advance(errors, hold)
            np.testing.assert_array_equal(features.integrators, ints[:, k])
        else:  # the paper PI's rule is directional: replay its logged integrators
            features.set_integrators(ints[:, k])
            features.last_errors = errors
        # the controller's critic rows at the logged action are the dataset's rows
        base = critic.base(obs[:, k], errors, unheld, held)
        rows = critic.with_actions(base, act[:, k][:, None, :])
        if plant == "poly":
            np.testing.assert_array_equal(rows, expected_rows[:, k])
        else:
            np.testing.assert_array_equal(rows[:, :6], expected_rows[:, k, :6])
            np.testing.assert_array_equal(rows[:, 10:], expected_rows[:, k, 10:])


def test_weight_schedule_poly_corridor_by_hand():
    config = ControlConfig(corridor=(0.04, 0.04), corridor_steps=2, settled_w_du=1.0)
    schedule = WeightSchedule(config, 2)
    schedule.reset(2)
    inside, outside = np.array([0.03, -0.01]), np.array([0.05, 0.0])
    w = schedule.update(0, np.array([inside, inside]))
    assert w[:, 2].tolist() == [0.025, 0.025]  # one step inside is not enough
    w = schedule.update(1, np.array([inside, outside]))
    assert w[:, 2].tolist() == [1.0, 0.025]  # episode 0: two consecutive steps
    w = schedule.update(2, np.array([outside, inside]))
    assert w[:, 2].tolist() == [1.0, 0.025]  # latched; episode 1's counter restarted


def test_weight_schedule_paper_per_step_and_after_step():
    corridor = tuple(np.array([3.0, 0.4, 0.8]) / np.array([64.0, 7.0, 9.0]))
    config = ControlConfig(
        w_du=11.04,
        settled_w_du=15.04,
        corridor=corridor,
        corridor_steps=1,
        corridor_inclusive=True,
        latch=False,
        settle_after_step=235,
    )
    schedule = WeightSchedule(config, 3)
    schedule.reset(1)
    edge = np.array([[3.0 / 64.0, 0.0, 0.0]])  # on the corridor's edge: inside (≤)
    far = np.array([[1.0, 0.0, 0.0]])
    assert schedule.update(10, edge)[0, 2] == 15.04
    assert schedule.update(11, far)[0, 2] == 11.04  # not latched
    assert schedule.update(236, far)[0, 2] == 15.04  # k > 235


def test_initial_action_and_config_checks():
    assert initial_action(PAPER, ControlConfig(initial_action=())).tolist() == [0, 0, 0, 0]
    assert initial_action(POLY, ControlConfig(initial_action=(0.7, 0.5))).tolist() == [0.7, 0.5]
    with pytest.raises(ConfigError, match="initial_action"):
        initial_action(POLY, ControlConfig(initial_action=(0.7,)))
    with pytest.raises(ConfigError, match="unknown solver"):
        ControlConfig(solver="cma")  # type: ignore[arg-type]


def test_normalisation_scales_come_from_the_models():
    class Critic:
        return_stats_ = {"std": 250.0}

    class Manifold:
        phi_stats_ = {"scaled": {"p95": 0.02, "p99": 0.05}, "raw": {"p95": 3.0}}

    config = ControlConfig(normalize=True, phi_space="scaled", phi_percentile=99)
    scales = objective_scales(Critic(), Manifold(), config)
    assert (scales.q, scales.phi) == (250.0, 0.05)
    assert objective_scales(Critic(), Manifold(), ControlConfig()).q == 1.0
    with pytest.raises(ConfigError, match="phi_percentile 90"):
        objective_scales(Critic(), Manifold(), ControlConfig(normalize=True, phi_percentile=90))


def test_iql_wrapper_clips_and_holds_integrators():
    class Policy:
        state_features = POLY.state_features

        def predict_actions(self, states):
            states = np.asarray(states)
            return np.column_stack([np.full(len(states), 1.7), 0.5 + 0 * states[:, 0]])

    controller = IQLController(POLY_PLANT, Policy())
    traj = run_episodes(POLY_PLANT, controller, _rngs(2), n_steps=5)
    assert np.all(traj.actions[:, :, 0] == 1.0) and np.all(traj.actions[:, :, 1] == 0.5)
    assert np.all(traj.integrators[:, :, 0] == 0.0)  # u_I on its bound: held
    np.testing.assert_allclose(
        traj.integrators[:, -1, 1], traj.errors[:, :, 1].sum(axis=1) * 1800 / 1000
    )


def test_control_config_round_trips_through_a_dict():
    from hoflon_cli.config import config_from_dict, config_to_dict
    from hoflon_cli.control.config import control_config_from_dict

    config = ControlConfig(
        w_ae=5.0,
        settled_w_du=15.04,
        corridor=(0.1, 0.2, 0.3),
        phi_space="scaled",
        batched=BatchedSolverConfig(global_points=16, cloud_radii=(0.05,)),
    )
    assert control_config_from_dict(config_to_dict(config)) == config
    # manifests written before the cell walk was retired still load (its keys were always off)
    old = config_to_dict(config)
    old["batched"].update(walk_rounds=0, walk_steps=3)
    assert control_config_from_dict(old) == config
    with pytest.raises(ConfigError, match="unknown key 'walk_rounds'"):  # gone from user files
        config_from_dict(BatchedSolverConfig, {"walk_rounds": 1})
    with pytest.raises(ConfigError, match="warp"):
        ControlConfig(batched=BatchedSolverConfig(warp="rank"))  # type: ignore[arg-type]

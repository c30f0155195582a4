"""Closed-loop evaluation: seeds, chunking/jobs independence, metrics and simulator faults."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.control.config import BatchedSolverConfig, ControlConfig
from hoflon_cli.control.controller import HoflonController
from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.evaluate.closed_loop import (
    EVALUATION_SPAWN_KEY,
    VALIDATION_SPAWN_KEY,
    episode_seeds,
    evaluate,
)
from hoflon_cli.plants import PAPER
from hoflon_cli.plants.paper import PaperMachine
from hoflon_cli.policies import PIPolicy

SPEC = PAPER.spec
SMALL = BatchedSolverConfig(global_points=8, line_steps=2, cloud_points=4, refine_rounds=1)


class Critic:
    features = SPEC.critic_features

    def predict(self, X):
        X = np.asarray(X)
        names = list(self.features)
        # reward pushing U1 and U2 up when e1, e2 are positive (a crude servo)
        return (
            X[:, names.index("e1")] * X[:, names.index("U1")]
            + X[:, names.index("e2")] * X[:, names.index("U2")]
            - 0.1 * X[:, names.index("U3")] ** 2
        )


class Manifold:
    features = SPEC.aae_features

    def reconstruction_error(self, X, space="raw"):
        return np.mean(np.asarray(X) ** 2, axis=1)


def _hoflon():
    config = ControlConfig(
        w_q=1.0, w_ae=0.1, w_du=0.5, batched=SMALL, initial_action=(0.0, 0.0, 0.0, 0.5)
    )
    return HoflonController(PAPER, Critic(), Manifold(), config)


def test_evaluation_seeds_are_disjoint_from_datasets_and_validation():
    dataset = [s.generate_state(4).tolist() for s in np.random.SeedSequence(0).spawn(5)]
    evaluation = [s.generate_state(4).tolist() for s in episode_seeds(0, 5)]
    validation = [s.generate_state(4).tolist() for s in episode_seeds(0, 5, "validation")]
    assert not set(map(tuple, dataset)) & set(map(tuple, evaluation))
    assert not set(map(tuple, evaluation)) & set(map(tuple, validation))
    assert episode_seeds(0, 1)[0].spawn_key == (EVALUATION_SPAWN_KEY, 0)
    assert episode_seeds(0, 1, "validation")[0].spawn_key == (VALIDATION_SPAWN_KEY, 0)
    with pytest.raises(ConfigError, match="purpose"):
        episode_seeds(0, 1, "test")


def test_hoflon_rollout_frame_and_metrics():
    rollout = evaluate(PAPER, _hoflon(), 3, seed=1, n_steps=12, chunk_size=2)
    frame = rollout.to_pandas()
    assert list(frame.columns[: len(SPEC.columns)]) == list(SPEC.columns)
    for name in ("q_hat", "phi_lat", "objective", "solve_ms", "status"):
        assert name in frame.columns
    assert len(frame) == 36 and (frame["status"] == "ok").all()
    episodes = rollout.episodes
    assert episodes["run_id"].tolist() == [0, 1, 2]
    reward = frame.groupby("run_id")["reward"].sum().to_numpy()
    np.testing.assert_allclose(episodes["cumulative_reward"], reward)
    assert "mean_solve_ms" in episodes.columns
    assert rollout.summary()["n_episodes"] == 3
    assert rollout.metadata["purpose"] == "evaluation"


def test_results_do_not_depend_on_jobs_or_chunking():
    one = evaluate(PAPER, _hoflon(), 4, seed=2, n_steps=10, chunk_size=4).frame
    two = evaluate(PAPER, _hoflon(), 4, seed=2, n_steps=10, chunk_size=1, jobs=2).frame
    timing = ["solve_ms"]
    pd.testing.assert_frame_equal(one.drop(columns=timing), two.drop(columns=timing))


def test_pi_through_the_same_runner_and_validation_stream_differs():
    evaluation = evaluate(PAPER, PIPolicy(PAPER), 2, seed=0, n_steps=5)
    validation = evaluate(PAPER, PIPolicy(PAPER), 2, seed=0, n_steps=5, purpose="validation")
    assert "solve_ms" not in evaluation.frame.columns
    assert not np.array_equal(evaluation.frame["Y1"], validation.frame["Y1"])


class FaultyPaper(PaperMachine):
    """Fails the whole batch at step 3 if any episode started with x0[0] > 0.05; pays a NaN
    reward at step 2 to episodes that started with x0[0] < −0.05."""

    def transition(self, x, actions):
        self.calls = getattr(self, "calls", 0) + 1
        if not hasattr(self, "x0"):
            self.x0 = x.copy()
        return super().transition(x, actions)

    def initial_state(self, rngs):
        x = super().initial_state(rngs)
        self.x0, self.calls = x.copy(), 0
        return x

    def measure(self, x, rngs):
        if getattr(self, "calls", 0) == 3 and np.any(self.x0[:, 0] > 0.05):
            raise PlantError("integrator failed")
        return super().measure(x, rngs)

    def reward(self, metric, prev_metric, actions, prev_actions):
        r = super().reward(metric, prev_metric, actions, prev_actions)
        if getattr(self, "calls", 0) == 2:  # a non-finite reward where x0[0] < -0.05
            r = np.where(self.x0[:, 0] < -0.05, np.nan, r)
        return r


def test_simulator_faults_end_an_episode_with_a_status():
    plant = FaultyPaper(n_steps=6)
    seeds = episode_seeds(7, 8)
    x0 = np.array([np.random.default_rng(s).uniform(-0.1, 0.1, 10)[0] for s in seeds])
    assert (x0 > 0.05).any() and (x0 < -0.05).any() and (np.abs(x0) <= 0.05).any()
    rollout = evaluate(plant, PIPolicy(PAPER), 8, seed=7, chunk_size=4)
    status = rollout.episodes.set_index("run_id")["status"]
    for i, value in enumerate(x0):
        expected = "failed" if value > 0.05 else ("non-finite" if value < -0.05 else "ok")
        assert status[i] == expected
    failed = status[status == "failed"].index
    assert not rollout.frame["run_id"].isin(failed).any()
    assert rollout.summary()["n_not_ok"] == int((np.abs(x0) > 0.05).sum())


def test_real_models_jobs_independence_and_logged_terms(toy):
    # the toy store's tiny-but-real critic and AAE (small profile, 4-run paper dataset)
    critic, aae = toy["paper"].critic, toy["paper"].aae
    config = ControlConfig(
        w_q=0.5313,
        w_ae=5.0,
        w_du=11.04,
        phi_space="scaled",
        batched=SMALL,
        initial_action=(0.0, 0.0, 0.0, 0.5),
    )
    controller = HoflonController(PAPER, critic, aae, config)
    one = evaluate(PAPER, controller, 3, seed=4, n_steps=8, chunk_size=3).frame
    two = evaluate(PAPER, controller, 3, seed=4, n_steps=8, chunk_size=1, jobs=2).frame
    pd.testing.assert_frame_equal(one.drop(columns=["solve_ms"]), two.drop(columns=["solve_ms"]))
    # the logged critic value is the critic at the logged row
    rows = one[list(SPEC.critic_features)].to_numpy()
    np.testing.assert_allclose(one["q_hat"], critic.predict(rows), rtol=0, atol=1e-9)


def test_iql_wrapper_with_a_real_policy(toy):
    from hoflon_cli.control.iql_policy import IQLController

    iql = toy["paper"].iql
    rollout = evaluate(PAPER, IQLController(PAPER, iql), 2, seed=0, n_steps=6)
    frame = rollout.frame
    states = frame[list(SPEC.state_features)].to_numpy()
    actions = frame[list(SPEC.action_names)].to_numpy()
    assert np.all(np.abs(actions) <= 1)
    # where no action is on a bound, the logged state is the one the policy saw
    inside = np.all(np.abs(actions) < 1, axis=1)
    np.testing.assert_allclose(iql.predict_actions(states[inside]), actions[inside], atol=1e-12)
    assert (rollout.episodes["status"] == "ok").all()

"""Models relative to the target (``condition = "deviation"``, docs/method.md §5.5).

One critic, AAE and IQL policy learn from the runs of every grade change in coordinates
relative to each run's target: the errors, the integrators and every input minus the target
grade's steady-state input. A controller on a change towards grade j reads the same models with
grade j's inputs as the origin (``jobs.models.for_change``).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.features import FeatureLayout
from hoflon_cli.control.trees import critic_action_knots, critic_trees
from hoflon_cli.data.generate import generate_mixed, plan_mixed
from hoflon_cli.data.io import TRANSITION_COLUMN
from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.data import relative_to_targets
from hoflon_cli.jobs.models import for_change
from hoflon_cli.learn.aae import AAEConfig, train_aae
from hoflon_cli.learn.critic import CriticConfig, train_critic
from hoflon_cli.learn.iql import IQLConfig, train_iql
from hoflon_cli.learn.relative import RelativeCritic, RelativeManifold, RelativePolicy
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.paper import PAPER_GRADES
from hoflon_cli.store import ArtifactStore
from tests.jobs.test_grade_conditioning import LISTED, SEED, _files, train_mixed

RELATIVE = """
[critic]
condition = "deviation"
[aae]
condition = "deviation"
[iql]
condition = "deviation"
"""


def _frame(n_steps: int = 12) -> pd.DataFrame:
    plan = plan_mixed(PAPER, PAPER_GRADES.parse_list(LISTED), 2, seed=SEED, n_held_out=1)
    return generate_mixed(PAPER, plan, n_steps=n_steps).frame


def test_the_relative_spec_reads_errors_not_outputs() -> None:
    spec, relative = PAPER.spec, PAPER.spec.relative()
    assert relative.critic_features == ("e1", "e2", "e3", "int1", "int2", "int3", "int4",
                                        "U1", "U2", "U3", "U4")  # fmt: skip
    assert relative.state_features == relative.critic_features[:7]
    assert relative.aae_features == relative.critic_features
    assert "Y1" in spec.critic_features  # the plant's own spec is unchanged


def test_every_input_is_moved_by_its_runs_target() -> None:
    frame = _frame(4)
    moved = relative_to_targets(frame, PAPER)
    actions = list(PAPER.spec.action_names)
    for _, rows in frame.groupby("run_id"):
        target = rows[TRANSITION_COLUMN].iloc[0].split("-")[1]
        expected = rows[actions].to_numpy() - np.array(PAPER_GRADES.inputs[target])
        np.testing.assert_allclose(moved.loc[rows.index, actions].to_numpy(), expected)
    others = [c for c in frame.columns if c not in actions]
    pd.testing.assert_frame_equal(moved[others], frame[others])
    with pytest.raises(HoflonError, match="grade changes"):
        relative_to_targets(frame, POLY)


@pytest.fixture(scope="module")
def relative_models() -> dict[str, object]:
    """A small critic, AAE and IQL policy trained relative to the target."""
    moved = relative_to_targets(_frame(), PAPER)
    spec = PAPER.spec.relative()
    models: dict[str, object] = {}
    for kind, config, train in (
        ("critic", CriticConfig, train_critic),
        ("aae", AAEConfig, train_aae),
        ("iql", IQLConfig, train_iql),
    ):
        settings = load_config(config, PAPER, kind, profile="small")
        models[kind], _ = train(moved, spec, replace(settings, condition="deviation"), seed=0)
    return models


def test_a_change_reads_the_models_with_its_targets_inputs_as_origin(relative_models) -> None:
    change = PAPER.for_transition("E-F")  # no run went E -> F, nor any to F from E
    origin = np.array(PAPER_GRADES.inputs["F"])
    critic = for_change(relative_models["critic"], change)
    aae = for_change(relative_models["aae"], change)
    iql = for_change(relative_models["iql"], change)
    assert isinstance(critic, RelativeCritic) and isinstance(aae, RelativeManifold)
    assert isinstance(iql, RelativePolicy)
    assert for_change(critic, change) is critic  # a model given its origin stays as it is
    rng = np.random.default_rng(0)
    features = critic.features
    actions = [features.index(a) for a in PAPER.spec.action_names]
    rows = rng.uniform(-1.0, 1.0, (400, len(features)))
    moved = rows.copy()
    moved[:, actions] -= origin
    # the critic at a row of the plant's own inputs is the trained critic at the moved row
    np.testing.assert_array_equal(critic.predict(rows), relative_models["critic"].predict(moved))
    np.testing.assert_array_equal(
        aae.reconstruction_error(rows), relative_models["aae"].reconstruction_error(moved)
    )
    states = rows[:, : len(iql.state_features)]
    inner = relative_models["iql"].predict_actions(states, np.full(4, -np.inf), np.full(4, np.inf))
    np.testing.assert_allclose(
        iql.predict_actions(states),
        np.clip(inner + origin, PAPER.spec.action_low, PAPER.spec.action_high),
    )
    # another target moves the same model elsewhere
    other = for_change(relative_models["critic"], PAPER.for_transition("A-C"))
    assert not np.array_equal(other.predict(rows), critic.predict(rows))


def test_the_compiled_walks_see_the_moved_trees(relative_models) -> None:
    change = PAPER.for_transition("C-F")
    critic = for_change(relative_models["critic"], change)
    spec = change.spec
    layout = FeatureLayout(spec, critic.features, "critic")
    trees = critic_trees(critic, layout, spec)
    assert trees is not None
    rng = np.random.default_rng(1)
    rows = rng.uniform(-1.0, 1.0, (300, len(critic.features)))
    np.testing.assert_array_equal(trees.predict(rows), critic.predict(rows).astype(np.float32))
    # the lattice of every action is the trained one moved by the target's input
    inner = critic_action_knots(relative_models["critic"], spec)
    moved = critic_action_knots(critic, spec)
    origin = PAPER_GRADES.inputs["F"]
    for j in range(spec.n_actions):
        np.testing.assert_allclose(moved[j], np.unique(inner[j] + origin[j]), atol=1e-6)


@pytest.fixture
def relative_artifacts(store: Path, cli, tmp_path: Path) -> dict[str, str]:
    return train_mixed(store, cli, tmp_path / "relative.toml", RELATIVE)


def test_relative_models_control_every_change_and_one_never_logged(
    store: Path, cli, relative_artifacts: dict[str, str]
) -> None:
    artifacts = ArtifactStore(store)
    for kind in ("critic", "aae", "iql"):
        meta = json.loads(
            (artifacts.resolve(relative_artifacts[kind]).path / "model.json").read_text()
        )
        assert meta["config"]["condition"] == "deviation"
        assert not {"Y1", "Y2", "Y3"} & set(meta["features"])
    models = ("--critic", relative_artifacts["critic"], "--aae", relative_artifacts["aae"])
    models += ("--iql", relative_artifacts["iql"])
    run = ("--episodes", "2", "--steps", "8", "--profile", "small", "--seed", "3", *models)
    changes = LISTED + ",E-C"  # E -> C: a change and a start grade no run had
    for policy in ("hoflon", "iql"):
        mixed = cli.json_out(
            cli(store, "control", "--plant", "paper", "--transitions", changes, "--policy",
                policy, *run, json=True)
        )  # fmt: skip
        table = pd.read_parquet(artifacts.resolve(mixed["artifact"]).file("episodes.parquet"))
        assert (table["status"] == "ok").all() and len(table) == 10


def test_a_relative_model_of_a_plant_without_grades_is_one_line(
    store: Path, cli, tmp_path: Path
) -> None:
    config = tmp_path / "relative.toml"
    config.write_text(RELATIVE, encoding="utf-8")
    before = _files(store)
    for kind in ("critic", "aae", "iql"):
        args = (f"train-{kind}", "--plant", "poly", "--profile", "small", "--config", str(config))
        result = cli(store, *args, ok=False)
        assert result.exit_code not in (0, 1) and "grade changes" in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1
    assert _files(store) == before


def test_a_relative_ensemble_or_sparse_gp_critic_is_refused() -> None:
    from hoflon_cli.errors import ConfigError

    for settings in ({"members": 3}, {"model": "sparse-gp"}):
        with pytest.raises(ConfigError, match="deviation"):
            CriticConfig(condition="deviation", **settings)
    assert CriticConfig(condition="deviation").members == 1


def _grade_losses():
    import importlib.util
    import sys

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "grade_losses.py"
    spec = importlib.util.spec_from_file_location("hoflon_grade_losses", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_loss_analysis_splits_the_gap_to_the_oracle_and_scores_the_critic(
    store: Path, cli, relative_artifacts: dict[str, str]
) -> None:
    losses = _grade_losses()
    models = ("--critic", relative_artifacts["critic"], "--aae", relative_artifacts["aae"])
    run = ("--plant", "paper", "--transitions", "A-D,E-C", "--episodes", "2", "--steps", "8")
    run += ("--profile", "small", "--seed", "3")
    for policy in ("hoflon", "oracle"):
        cli(store, "control", *run, "--policy", policy, *(models if policy == "hoflon" else ()))
    result = losses.analyse(store, episodes=2, phases=[0, 3, 6], early=4)
    assert list(result["changes"]) == ["A-D", "E-C"]
    artifacts = ArtifactStore(store)
    hoflon = artifacts.resolve(result["hoflon"])
    steps = pd.read_parquet(hoflon.file("steps.parquet"))
    gamma = artifacts.resolve(relative_artifacts["critic"]).config["gamma"]
    for label, row in result["changes"].items():
        # the phases split the whole gap to the oracle
        gap = row["hoflon"] - row["oracle"]
        assert sum(row["lost_by_phase"].values()) == pytest.approx(gap)
        # the critic's error: the change's critic at the visited rows minus what followed
        visited = steps[steps["transition"] == label]
        critic = for_change(
            _trained_critic(store, relative_artifacts),
            PAPER.for_transition(label),
        )
        q = critic.predict(visited[list(critic.features)].to_numpy())
        returns = np.zeros(len(visited))
        for _, rows in visited.groupby("run_id").indices.items():
            acc = 0.0
            for k in rows[::-1]:
                acc = visited["reward"].to_numpy()[k] + gamma * acc
                returns[k] = acc
        assert row["critic_visited"]["rmse"] == pytest.approx(np.sqrt(np.mean((q - returns) ** 2)))
    assert result["changes"]["E-C"]["critic_logged"] == {}  # no run went E -> C


def _trained_critic(store: Path, ids: dict[str, str]):
    from hoflon_cli.learn.critics import load_critic

    return load_critic(ArtifactStore(store).resolve(ids["critic"]).path)

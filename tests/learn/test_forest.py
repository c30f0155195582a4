"""The compact forest: read from XGBoost's binary model, predicting exactly what XGBoost predicts.

Every tree layout hoflon trains is checked for bit-identical float32 outputs against
``booster.inplace_predict``: both plants' critic configs (few trees, full depth), the IQL
boosters (weighted fits, their own depths), trees with missing values, single-leaf trees and
several base scores.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.learn.critic import BoosterConfig, CriticConfig, QCritic, fit_booster
from hoflon_cli.learn.features import feature_matrix
from hoflon_cli.learn.forest import LEAF, Forest, parse_ubjson, read_forest
from hoflon_cli.learn.iql import IQLConfig
from hoflon_cli.plants import PAPER, POLY

PLANTS = {"poly": POLY, "paper": PAPER}


def _assert_exact(booster: Any, X: np.ndarray) -> Forest:
    """The forest of ``booster`` predicts ``X`` bit for bit as XGBoost does."""
    forest = read_forest(booster)
    expected = booster.inplace_predict(np.ascontiguousarray(X))
    got = forest.predict(X)
    assert got.dtype == np.float32 and expected.dtype == np.float32
    np.testing.assert_array_equal(got.view(np.int32), expected.view(np.int32))
    return forest


def _rows(X: np.ndarray, seed: int, n: int = 400) -> np.ndarray:
    """Training rows, rows spread beyond the data, and rows exactly on split thresholds."""
    rng = np.random.default_rng(seed)
    low, high = X.min(axis=0), X.max(axis=0)
    spread = high - low + 1e-3
    wide = rng.uniform(low - 0.2 * spread, high + 0.2 * spread, (n, X.shape[1]))
    return np.concatenate([X[: 2 * n], wide])


def _on_thresholds(forest: Forest, X: np.ndarray, seed: int) -> np.ndarray:
    """Rows of ``X`` with some features set exactly on, and one float32 step beside, thresholds."""
    rng = np.random.default_rng(seed)
    rows = X[rng.integers(0, len(X), 300)].copy()
    inner = np.flatnonzero(~forest.is_leaf)
    picks = rng.choice(inner, 300)
    t = forest.threshold[picks]
    shift = rng.integers(-1, 2, 300)  # −1, 0, +1 float32 steps
    value = np.where(shift < 0, np.nextafter(t, np.float32(-np.inf)), t)
    value = np.where(shift > 0, np.nextafter(t, np.float32(np.inf)), value)
    rows[np.arange(300), forest.feature[picks]] = value
    return rows


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_the_critic_configs_at_full_depth_predict_exactly(plant: str, toy: Any) -> None:
    definition = PLANTS[plant]
    config = replace(load_config(CriticConfig, definition, "critic"), n_estimators=6)
    frame = toy[plant].frame
    X = feature_matrix(frame, definition.spec.critic_features)
    y = frame["reward"].to_numpy() * np.linspace(1.0, 2.0, len(frame))
    critic = QCritic(definition.spec.critic_features, definition.spec.id, config).fit(X, y)
    forest = _assert_exact(critic.booster_, _rows(X, 0))
    _assert_exact(critic.booster_, _on_thresholds(forest, X, 1))
    assert forest.depth == config.max_depth  # the data fill the full depth
    assert len(forest.roots) == 6 and forest.n_features == X.shape[1]


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_the_iql_booster_layouts_predict_exactly(plant: str, toy: Any) -> None:
    definition = PLANTS[plant]
    iql = load_config(IQLConfig, definition, "iql")
    frame = toy[plant].frame
    X = feature_matrix(frame, definition.spec.critic_features)
    rng = np.random.default_rng(2)
    weights = rng.uniform(0.0, 50.0, len(X))  # advantage weights, as IQL's policy fits use
    for i, booster_config in enumerate((iql.q, iql.v, iql.policy)):
        small = replace(booster_config, n_estimators=5)
        booster = fit_booster(X, X[:, -1] + X[:, 0], small, seed=i, weights=weights)
        _assert_exact(booster, _rows(X, i))
    # the toy store's trained IQL model: its Q, V and policy boosters
    model = toy[plant].iql
    S = feature_matrix(frame, model.state_features)
    _assert_exact(model.q_booster_, _rows(X, 3, 100))
    _assert_exact(model.v_booster_, _rows(S, 4, 100))
    for booster in model.policy_boosters_:
        _assert_exact(booster, _rows(S, 5, 100))


def _train(X: np.ndarray, y: np.ndarray, rounds: int = 8, **params: Any) -> Any:
    import xgboost

    settings = {"tree_method": "hist", "max_depth": 5, "nthread": 1, "seed": 0, **params}
    return xgboost.train(settings, xgboost.DMatrix(X, label=y), num_boost_round=rounds)


def test_missing_values_follow_each_split_s_default_child() -> None:
    rng = np.random.default_rng(3)
    X = rng.normal(size=(2000, 5))
    y = 3 * X[:, 0] + np.sin(4 * X[:, 1]) + X[:, 2] * X[:, 3]
    # missing values in training make XGBoost learn both default directions
    X[rng.uniform(size=X.shape) < 0.15] = np.nan
    X[:500, 1] = np.where(y[:500] > 0, np.nan, X[:500, 1])
    booster = _train(X, y, rounds=20)
    forest = read_forest(booster)
    inner = ~forest.is_leaf
    assert forest.default_left[inner].any() and not forest.default_left[inner].all()
    rows = _rows(np.nan_to_num(X), 4)
    rows[rng.uniform(size=rows.shape) < 0.3] = np.nan
    rows[:50] = np.nan  # every feature missing
    _assert_exact(booster, rows)


def test_single_leaf_trees_and_base_scores() -> None:
    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 3))
    y = 1000.0 + 10 * X[:, 0]
    # no split can satisfy the child weight: every tree is one leaf
    stump = _train(X, y, rounds=4, min_child_weight=1e9)
    forest = _assert_exact(stump, X)
    assert forest.is_leaf.all() and len(forest.nodes) == 4
    assert np.all(forest.nodes[:, 0] == LEAF)
    for base_score in (0.0, -123.456, 5e4, 1e-7):
        booster = _train(X, y, base_score=base_score)
        assert read_forest(booster).base_score == np.float32(base_score)
        _assert_exact(booster, _rows(X, 6))
    averaged = _train(X, y)  # the default: the base score estimated from the targets
    assert abs(read_forest(averaged).base_score - y.mean()) < 1.0
    _assert_exact(averaged, _rows(X, 7))


def test_a_saved_and_loaded_critic_reads_the_same_forest(tmp_path: Any, toy: Any) -> None:
    critic = toy["paper"].critic
    directory = tmp_path / "critic"
    critic.save(directory)
    again = QCritic.load(directory)
    a, b = read_forest(critic.booster_), read_forest(again.booster_)
    np.testing.assert_array_equal(a.nodes, b.nodes)
    assert a.base_score == b.base_score
    X = feature_matrix(toy["paper"].frame, critic.features)
    _assert_exact(again.booster_, X)
    assert read_forest(critic.booster_) is a  # read once per booster


def test_nodes_are_in_pre_order_and_the_tree_walks_match_the_json_model(toy: Any) -> None:
    booster = toy["poly"].critic.booster_
    forest = read_forest(booster)
    index = np.arange(len(forest.nodes))
    inner = ~forest.is_leaf
    np.testing.assert_array_equal(forest.left[inner], index[inner] + 1)  # left follows parent
    assert np.all(forest.right[inner] > index[inner] + 1)
    trees = json.loads(bytes(booster.save_raw("json")))["learner"]["gradient_booster"]
    trees = trees["model"]["trees"]
    assert len(forest.roots) == len(trees)
    for t, tree in enumerate(trees):
        end = forest.roots[t + 1] if t + 1 < len(trees) else len(forest.nodes)
        got = forest.threshold[forest.roots[t] : end]
        expected = np.asarray(tree["split_conditions"], dtype=np.float32)
        np.testing.assert_array_equal(np.sort(got), np.sort(expected))


def test_the_ubjson_reader_equals_the_json_model(toy: Any) -> None:
    booster = toy["paper"].critic.booster_
    binary = parse_ubjson(bytes(booster.save_raw("ubj")))
    text = json.loads(bytes(booster.save_raw("json")))

    def same(a: Any, b: Any) -> None:
        if isinstance(a, dict):
            assert a.keys() == b.keys()
            for key in a:
                same(a[key], b[key])
        elif isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, np.asarray(b, dtype=a.dtype))
        elif isinstance(a, list):
            assert len(a) == len(b)
            for x, z in zip(a, b, strict=True):
                same(x, z)
        elif isinstance(a, float):
            assert np.float32(a) == np.float32(b)
        else:
            assert a == b

    same(binary, text)
    with pytest.raises(ValueError, match="UBJSON"):
        parse_ubjson(bytes(booster.save_raw("ubj"))[:1000])


def test_boosters_that_are_not_a_plain_ensemble_are_refused() -> None:
    import xgboost

    rng = np.random.default_rng(8)
    X = rng.normal(size=(200, 3))
    y = (X[:, 0] > 0).astype(float)
    params = {"nthread": 1, "max_depth": 2}
    logistic = _train(X, y, objective="binary:logistic")
    with pytest.raises(ValueError, match="transforms the margin"):
        read_forest(logistic)
    targets = xgboost.train(
        {**params, "tree_method": "hist"},
        xgboost.DMatrix(X, label=np.column_stack([y, 2 * y])),
        num_boost_round=2,
    )
    with pytest.raises(ValueError, match="several outputs"):
        read_forest(targets)
    linear = xgboost.train({**params, "booster": "gblinear"}, xgboost.DMatrix(X, label=y), 2)
    with pytest.raises(ValueError):
        read_forest(linear)
    dart = xgboost.train({**params, "booster": "dart"}, xgboost.DMatrix(X, label=y), 2)
    with pytest.raises(ValueError, match="dart"):
        read_forest(dart)


def test_a_forest_pickles_and_predicts_the_same(toy: Any) -> None:
    forest = read_forest(toy["poly"].critic.booster_)
    X = feature_matrix(toy["poly"].frame, toy["poly"].critic.features)
    copy = pickle.loads(pickle.dumps(forest))
    np.testing.assert_array_equal(copy.predict(X), forest.predict(X))
    with pytest.raises(ValueError, match="features"):
        forest.predict(X[:, :3])


def test_fitting_with_a_booster_config_keeps_the_exactness(toy: Any) -> None:
    frame = toy["poly"].frame
    X = feature_matrix(frame, POLY.spec.critic_features)
    booster = fit_booster(X, frame["reward"].to_numpy(), BoosterConfig(n_estimators=3), seed=0)
    _assert_exact(booster, X)

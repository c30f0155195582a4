"""Loop features: the error and integrator columns every policy and importer builds."""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.errors import PlantError
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.loops import LoopFeatures, LoopRule, bound_hold_mask


def _poly_obs(p: float, t: float) -> np.ndarray:
    return np.array([[5.0, 0.1, 1e-8, p, t]])


def test_poly_loop_features_by_hand():
    f = POLY.loop_features(n=1)
    e = f.errors(_poly_obs(0.75, 1.01))
    np.testing.assert_allclose(e, [[0.25, -0.01]])
    f.advance(e, np.array([[False, True]]))
    np.testing.assert_allclose(f.integral, [[450.0, 0.0]])  # 0.25 * 1800 s; err_T held
    np.testing.assert_allclose(f.integrators, [[0.45, 0.0]])  # dataset units: /1000
    np.testing.assert_array_equal(f.last_errors, e)
    f.advance(e, None)
    np.testing.assert_allclose(f.integrators, [[0.9, -0.018]])
    with pytest.raises(PlantError, match="shape"):
        f.advance(np.zeros((2, 2)), None)


def test_paper_loop_features_by_hand():
    f = PAPER.loop_features(n=2)
    obs = np.array([[0.0, 0.0, 0.0], [0.5, 1.0, -0.1]])
    e = f.errors(obs)
    np.testing.assert_allclose(e[1], [0.09375, 0.428571428571, 0.1], rtol=1e-9)
    np.testing.assert_array_equal(f.loop_errors(e), e[:, [0, 1, 2, 0]])
    hold = np.array([[False] * 4, [False, True, False, True]])
    f.advance(e, hold)
    np.testing.assert_allclose(f.integrators[0], f.loop_errors(e)[0])
    np.testing.assert_allclose(f.integrators[1], [0.09375, 0.0, 0.1, 0.0])


def test_bound_hold_mask():
    spec = POLY.spec
    mask = bound_hold_mask(np.array([[0.0, 0.5], [0.3, 1.0]]), spec)
    np.testing.assert_array_equal(mask, [[True, False], [False, True]])


def test_hold_rule_preview_and_logged_integrators():
    f = POLY.loop_features(n=2)
    actions = np.array([[0.0, 0.5], [0.3, 1.0]])
    np.testing.assert_array_equal(f.hold_mask(actions), bound_hold_mask(actions, POLY.spec))
    never = LoopFeatures(POLY.spec, LoopRule(loop_map=(0, 1), increment=1800.0, hold="never"))
    assert never.hold_mask(actions) is None
    # preview: the columns advance(errors) would give with nothing held, without advancing
    f.set_integrators(np.array([[0.1, -0.2], [0.0, 0.3]]))  # dataset units (/1000)
    np.testing.assert_allclose(f.integral, [[100.0, -200.0], [0.0, 300.0]])
    e = f.errors(np.tile(_poly_obs(0.75, 1.01), (2, 1)))
    before = f.integral.copy()
    preview = f.preview(e)
    np.testing.assert_array_equal(f.integral, before)
    np.testing.assert_allclose(preview, [[0.55, -0.218], [0.45, 0.282]])
    f.advance(e, None)
    np.testing.assert_array_equal(f.integrators, preview)


def test_a_loop_rule_must_map_every_integrator():
    with pytest.raises(PlantError, match="the loop rule maps 1 integrators, the spec has 2"):
        LoopFeatures(POLY.spec, LoopRule(loop_map=(0,)))

"""The CSTR's compiled integrator equals the NumPy loop it replaced, bit for bit."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hoflon_cli.errors import PlantError
from hoflon_cli.plants import poly as poly_mod
from hoflon_cli.plants.poly import PolyParams


def _both(xs: np.ndarray, actions: np.ndarray, p: PolyParams) -> tuple[np.ndarray, np.ndarray]:
    u = poly_mod.actions_to_physical(actions, p)
    reference = poly_mod._integrate_extrapolation_numpy(xs, u, 1800.0, p)
    return reference, poly_mod._integrate_extrapolation(xs, u, 1800.0, p)


def _numpy_exp_is_the_c_librarys() -> bool:
    """Whether NumPy's float64 exp rounds as the C library's (the kernel calls the latter).

    On x86 CPUs without AVX-512 (this project's machines) NumPy's loop calls the C library;
    with AVX-512 it has a vectorised exp of its own, which may differ in the last bit, and then
    the two integrators can only agree to rounding.
    """
    values = -np.random.default_rng(0).uniform(0.0, 60.0, 20_000)
    return all(
        math.exp(v) == e for v, e in zip(values.tolist(), np.exp(values).tolist(), strict=True)
    )


EXACT = _numpy_exp_is_the_c_librarys()


def _bitwise(a: np.ndarray, b: np.ndarray) -> bool:
    return (
        a.dtype == b.dtype
        and a.shape == b.shape
        and bool(np.all(a.view(np.uint64) == b.view(np.uint64)))
    )


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """The compiled states against the NumPy loop's: bit for bit (see EXACT)."""
    if not EXACT:  # see _numpy_exp_is_the_c_librarys
        return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-7, atol=1e-14))
    return _bitwise(a, b)


def _assert_identical_trajectories(p: PolyParams, n: int, steps: int, seed: int) -> None:
    """n trajectories from the start under random actions: every interval bit for bit."""
    rng = np.random.default_rng(seed)
    x = np.tile(poly_mod.initial_state(p), (n, 1))
    for _ in range(steps):
        reference, compiled = _both(x, rng.uniform(0.0, 1.0, (n, 2)), p)
        assert _same_bits(reference, compiled)
        x = reference


def test_trajectories_under_random_actions_are_bit_identical():
    _assert_identical_trajectories(PolyParams(), n=16, steps=60, seed=3)


@pytest.mark.parametrize(
    "changes",
    [
        {"a_d": 1.25 * PolyParams().a_d, "ua": 0.8 * PolyParams().ua},
        {"heat_of_reaction": 1.3 * PolyParams().heat_of_reaction, "feed_temperature": 340.0},
        {"order": 3, "rtol": 1e-6, "first_step": 300.0},
    ],
)
def test_perturbed_parameters_and_settings_are_bit_identical(changes):
    _assert_identical_trajectories(dataclasses.replace(PolyParams(), **changes), 8, 25, seed=4)


def test_the_numpy_reference_is_a_selectable_integrator():
    p = PolyParams()
    reference = dataclasses.replace(p, integrator="extrapolation-numpy")
    x = np.tile(poly_mod.initial_state(p), (4, 1))
    actions = np.random.default_rng(6).uniform(0.0, 1.0, (4, 2))
    for _ in range(5):
        compiled = poly_mod.integrate_interval(x, actions, p)
        assert _same_bits(compiled, poly_mod.integrate_interval(x, actions, reference))
        x = compiled


def test_an_episode_does_not_depend_on_its_batch():
    p = PolyParams()
    rng = np.random.default_rng(5)
    x = np.tile(poly_mod.initial_state(p), (6, 1))
    for _ in range(10):
        x = poly_mod.integrate_interval(x, rng.uniform(0.0, 1.0, (6, 2)), p)
    actions = rng.uniform(0.0, 1.0, (6, 2))
    batch = poly_mod.integrate_interval(x, actions, p)
    for i in range(6):
        alone = poly_mod.integrate_interval(x[i : i + 1], actions[i : i + 1], p)
        assert _bitwise(alone[0], batch[i])  # the kernel runs row by row: exact on any CPU


def test_a_non_finite_state_fails_as_the_numpy_loop_does():
    p = PolyParams()
    x = np.tile(poly_mod.initial_state(p), (3, 1))
    x[1, 0] = np.nan
    u = poly_mod.actions_to_physical(np.full((3, 2), 0.5), p)
    for integrate in (poly_mod._integrate_extrapolation_numpy, poly_mod._integrate_extrapolation):
        with pytest.raises(PlantError, match="step size underflow"):
            integrate(x, u, 1800.0, p)


def test_an_order_below_two_is_refused():
    p = dataclasses.replace(PolyParams(), order=1)
    x = poly_mod.initial_state(p)[None, :]
    with pytest.raises(PlantError, match="order must be at least 2"):
        poly_mod.integrate_interval(x, np.array([[0.5, 0.5]]), p)

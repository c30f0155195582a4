"""Perturbations change the plant exactly as docs/method.md §12 says (hand-checked numbers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.evaluate.closed_loop import episode_seeds, evaluate
from hoflon_cli.plants.paper import A_MATRIX, B_MATRIX, PAPER
from hoflon_cli.plants.perturb import (
    EpisodePerturbation,
    PerturbationLevel,
    PerturbedBatch,
    draw_perturbation,
    load_level,
    perturbation_seed,
)
from hoflon_cli.plants.poly import POLY, derivatives, initial_state
from hoflon_cli.policies.pi import PIPolicy


def _plain(plant, n_steps: int, **changes) -> EpisodePerturbation:
    """A perturbation that changes nothing but ``changes``."""
    spec = plant.spec
    values = dict(
        multipliers={},
        bias=np.zeros(spec.n_observations),
        drift=np.zeros(spec.n_observations),
        stuck=np.zeros((n_steps + 1, spec.n_observations), dtype=bool),
        dropped=np.zeros(n_steps + 1, dtype=bool),
        action_low=spec.action_low,
        action_high=spec.action_high,
    )
    values.update(changes)
    return EpisodePerturbation(**values)


def _run(plant, pert, actions, seed: int = 3):
    """Step one perturbed episode with fixed actions; (seen, true, applied) per step."""
    batch = PerturbedBatch(plant, [np.random.default_rng(seed)], [pert])
    batch.reset_state()
    seen, true, applied = [batch.observe()[0].copy()], [batch.true_observation[0].copy()], []
    for a in actions:
        result = batch.step(np.asarray(a, dtype=float)[None, :])
        seen.append(result.observation[0].copy())
        true.append(batch.true_observation[0].copy())
        applied.append(batch.last_actions[0].copy())
    return np.array(seen), np.array(true), np.array(applied)


def test_a_ten_percent_larger_pre_exponential_factor_gives_that_rate() -> None:
    nominal = POLY.make_simulator()
    faster = nominal.perturbed({"a_p": 1.1})
    assert faster.params.a_p == pytest.approx(1.1 * nominal.params.a_p, rel=1e-15)
    x = initial_state(nominal.params) * np.array([100.0, 100.0, 100.0, 100.0, 350.0])
    x[4] = 350.0  # a hot reactor with monomer and radicals
    x[2] = max(x[2], 1e-4)
    u = [1.0, 330.0]
    d0, d1 = derivatives(x, u, nominal.params), derivatives(x, u, faster.params)
    # dP/dt = k_p R M − D P: only the propagation rate changes, by exactly 10 %
    flow = (u[0] + nominal.params.monomer_feed + nominal.params.solvent_feed) / (1000.0 * 3600.0)
    prop0 = d0[3] + flow * x[3]
    prop1 = d1[3] + flow * x[3]
    assert prop1 == pytest.approx(1.1 * prop0, rel=1e-12)
    assert d1[1] == d0[1]  # the initiator balance has no propagation term


def test_unknown_group_is_a_plant_error_and_ones_return_the_plant() -> None:
    plant = POLY.make_simulator()
    assert plant.perturbed({"a_p": 1.0, "ua": 1.0}) is plant
    with pytest.raises(PlantError, match="no parameter group 'k_p'"):
        plant.perturbed({"k_p": 1.1})


def test_paper_gains_scale_one_column_and_pole_radii_become_a_power() -> None:
    plant = PAPER.make_simulator()
    out = plant.perturbed({"gain_U2": 1.2, "pole_radius": 1.1})
    np.testing.assert_allclose(out.b_matrix[:, 1], 1.2 * B_MATRIX[:, 1], rtol=1e-15)
    np.testing.assert_array_equal(out.b_matrix[:, 0], B_MATRIX[:, 0])
    radii = np.sort(np.abs(np.linalg.eigvals(A_MATRIX)))
    new = np.sort(np.abs(np.linalg.eigvals(out.a_matrix)))
    np.testing.assert_allclose(new, radii**1.1, rtol=1e-7)
    assert np.isrealobj(out.a_matrix)


def test_a_stuck_sensor_repeats_its_value() -> None:
    plant = POLY.make_simulator(n_steps=8)
    stuck = np.zeros((9, 5), dtype=bool)
    stuck[3:6, 4] = True  # T stuck at samples 3, 4, 5
    seen, true, _ = _run(plant, _plain(plant, 8, stuck=stuck), [[0.5, 0.5]] * 8)
    assert (seen[3:6, 4] == seen[2, 4]).all()
    assert seen[6, 4] == true[6, 4] and seen[2, 4] == true[2, 4]
    np.testing.assert_array_equal(seen[:, :4], true[:, :4])


def test_a_dropped_sample_repeats_the_whole_vector_and_ages() -> None:
    plant = PAPER.make_simulator(n_steps=6)
    dropped = np.zeros(7, dtype=bool)
    dropped[2:4] = True
    pert = _plain(plant, 6, dropped=dropped)
    batch = PerturbedBatch(plant, [np.random.default_rng(0)], [pert])
    batch.reset_state()
    seen, ages = [batch.observe()[0].copy()], [batch.sample_age[0].copy()]
    for _ in range(5):
        seen.append(batch.step(np.zeros((1, 4))).observation[0].copy())
        ages.append(batch.sample_age[0].copy())
    np.testing.assert_array_equal(seen[2], seen[1])
    np.testing.assert_array_equal(seen[3], seen[1])
    assert [a[0] for a in ages] == [0, 0, 1, 2, 0, 0]


def test_a_measurement_delay_of_one_sample_shifts_the_series_by_one() -> None:
    plant = PAPER.make_simulator(n_steps=6)
    actions = [[0.3, -0.2, 0.1, 0.5]] * 6
    seen, true, _ = _run(plant, _plain(plant, 6, measurement_delay=1), actions)
    np.testing.assert_array_equal(seen[1:], true[:-1])
    np.testing.assert_array_equal(seen[0], true[0])


def test_an_action_delay_of_one_sample_applies_the_previous_command() -> None:
    plant = PAPER.make_simulator(n_steps=4)
    commands = [[0.1, 0.0, 0.0, 0.5], [0.2, 0.0, 0.0, 0.5], [0.3, 0.0, 0.0, 0.5], [0.4, 0, 0, 0.5]]
    _, _, applied = _run(plant, _plain(plant, 4, action_delay=1), commands)
    np.testing.assert_array_equal(applied[0], np.zeros(4))  # the resting action
    np.testing.assert_array_equal(applied[1:], np.array(commands[:-1], dtype=float))


def test_range_loss_clips_the_actuator_and_bias_and_drift_add_up() -> None:
    plant = POLY.make_simulator(n_steps=4)
    high = plant.spec.action_high.copy()
    high[1] = 0.8
    bias = np.array([0.0, 0.0, 0.0, 0.01, -0.002])
    drift = np.array([0.0, 0.0, 0.0, 0.04, 0.0])
    pert = _plain(plant, 4, action_high=high, bias=bias, drift=drift)
    seen, true, applied = _run(plant, pert, [[0.5, 0.95]] * 4)
    assert (applied[:, 1] == 0.8).all() and (applied[:, 0] == 0.5).all()
    for k in range(5):
        np.testing.assert_allclose(seen[k] - true[k], bias + drift * k / 4, atol=1e-15)


def test_level_zero_reproduces_the_nominal_episodes_bit_for_bit() -> None:
    plant = POLY
    nominal = evaluate(plant, PIPolicy(plant, randomize=True), 3, 7, n_steps=10)
    zero = evaluate(
        plant, PIPolicy(plant, randomize=True), 3, 7, n_steps=10,
        perturbation=PerturbationLevel(name="zero"),
    )  # fmt: skip
    columns = list(plant.spec.columns)
    np.testing.assert_array_equal(nominal.frame[columns].to_numpy(), zero.frame[columns].to_numpy())
    np.testing.assert_array_equal(
        zero.frame[[f"seen_{o}" for o in plant.spec.observation_names]].to_numpy(),
        zero.frame[list(plant.spec.observation_names)].to_numpy(),
    )


def test_draws_come_from_their_own_stream_and_repeat() -> None:
    plant = PAPER.make_simulator()
    level = load_level("hard")
    seed = episode_seeds(0, 1)[0]
    a = draw_perturbation(
        level, plant, plant.parameter_groups, plant.sensor_spans,
        np.random.default_rng(perturbation_seed(seed)),
    )  # fmt: skip
    b = draw_perturbation(
        level, plant, plant.parameter_groups, plant.sensor_spans,
        np.random.default_rng(perturbation_seed(seed)),
    )  # fmt: skip
    assert a.multipliers == b.multipliers
    np.testing.assert_array_equal(a.stuck, b.stuck)
    assert all(0.7 <= m <= 1.3 for m in a.multipliers.values())
    assert np.all(np.abs(a.bias) <= 0.05 * np.asarray(plant.sensor_spans))
    assert perturbation_seed(seed).spawn_key[:-1] == seed.spawn_key


def test_the_shipped_levels_grow() -> None:
    easy, medium, hard = (load_level(n) for n in ("easy", "medium", "hard"))
    assert easy.parameters < medium.parameters < hard.parameters
    assert (easy.measurement_delay, medium.measurement_delay, hard.measurement_delay) == (0, 1, 2)
    assert load_level("nominal").is_nominal


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("stuck_probabilty = 0.1\n", "unknown perturbation 'stuck_probabilty'"),
        ("dropped_probability = -0.1\n", "dropped_probability must be non-negative"),
        ("parameters = 1.5\n", "parameters must be below 1"),
        ("stuck_steps = 1.5\n", "stuck_steps must be a whole number"),
        ("range_loss = 'big'\n", "range_loss must be a number"),
        ("parameters = \n", "not valid TOML"),
    ],
)
def test_bad_level_files_are_one_line_errors(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "level.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=message) as err:
        load_level(path)
    assert "\n" not in str(err.value)


def test_unknown_level_names_are_errors() -> None:
    with pytest.raises(ConfigError, match="unknown stress level 'extreme'"):
        load_level("extreme")
    with pytest.raises(ConfigError, match="cannot read stress level file"):
        load_level("/nonexistent/level.toml")


def test_safety_limits_count_each_crossing() -> None:
    poly, paper = POLY.make_simulator(), PAPER.make_simulator()
    obs = np.ones((1, 3, 5))
    obs[0, 1, 4] = 361.0 / 350.0
    flags = poly.safety.violations(poly.spec, obs, np.zeros((1, 3, 2)))
    assert flags.tolist() == [[False, True, False]]
    act = np.zeros((1, 3, 4))
    act[0, 1, 0] = 49.0 / 150.0  # U1 moves 49 L/min: inside
    act[0, 2, 0] = act[0, 1, 0] + 51.0 / 150.0  # then 51 L/min: a violation
    flags = paper.safety.violations(paper.spec, np.zeros((1, 3, 3)), act)
    assert flags.tolist() == [[False, False, True]]


def test_with_an_action_delay_the_first_delayed_move_is_not_a_violation() -> None:
    paper = PAPER.make_simulator()
    act = np.zeros((2, 4, 4))
    act[:, 2:, 0] = 0.9  # the first command arrives at step 2, a big move from the resting MVs
    act[1, 3, 0] = 0.0  # then a big move back in episode 1
    flags = paper.safety.violations(
        paper.spec, np.zeros((2, 4, 3)), act, first_move=np.array([3, 3])
    )
    assert flags.tolist() == [[False] * 4, [False, False, False, True]]
    assert paper.safety.violations(paper.spec, np.zeros((2, 4, 3)), act)[:, 2].all()


def test_cstr_instrument_ranges_fit_the_signals_they_measure() -> None:
    """A bias of a few percent of span is a plausible instrument error only if the span is of
    the signal's own size: each zero-based range covers the logged maximum and is at most ten
    times it, and the logged temperatures lie inside 300–400 K."""
    from hoflon_cli.data.generate import generate_dataset

    frame = generate_dataset("poly", 4, 0).frame
    plant = POLY.make_simulator()
    spans = dict(zip(plant.spec.observation_names, plant.sensor_spans, strict=True))
    for name in ("M", "I", "R", "P"):
        top = float(frame[name].max())
        assert top <= spans[name] <= 10.0 * top, name
    temperature = frame["T"].to_numpy() * 350.0
    assert 300.0 <= temperature.min() and temperature.max() <= 400.0
    assert spans["T"] == pytest.approx(100.0 / 350.0)

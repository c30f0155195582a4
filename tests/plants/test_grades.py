"""Grades of the paper machine: the inputs and steady states that hold them, grade changes.

The steady state of every grade must reproduce the grade's outputs inside the input bounds;
grade A is the nominal grade, so A -> D built through the grade machinery must be today's
benchmark bit for bit; a grade change starts at rest at its start grade.
"""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.data.rollout import run_episodes
from hoflon_cli.errors import PlantError
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.check import check_plant
from hoflon_cli.plants.grades import Transition, steady_state_inputs
from hoflon_cli.plants.paper import (
    A_MATRIX,
    B_MATRIX,
    C_MATRIX,
    GRADES,
    PAPER_GRADES,
    STEADY_STATE_GAIN,
    U_MAX,
    U_MIN,
    U_NOMINAL,
    U_NOMINAL_SCALED,
    Y_NOMINAL,
)
from hoflon_cli.policies.constant import ConstantPolicy


def _physical(u_scaled: np.ndarray) -> np.ndarray:
    return U_MIN + (U_MAX - U_MIN) * (np.asarray(u_scaled) + 1.0) / 2.0


@pytest.mark.parametrize("grade", sorted(GRADES))
def test_the_steady_state_of_every_grade_reproduces_its_outputs_inside_the_bounds(grade):
    u = np.array(PAPER_GRADES.inputs[grade])
    x = PAPER_GRADES.states[grade]
    assert np.all(u >= -1.0) and np.all(u <= 1.0)
    # at rest: x = A x + B (u_phys - U_nom), and the outputs are the grade's
    np.testing.assert_allclose(A_MATRIX @ x + B_MATRIX @ (_physical(u) - U_NOMINAL), x, atol=1e-9)
    np.testing.assert_allclose(Y_NOMINAL + C_MATRIX @ x, GRADES[grade], rtol=0, atol=1e-9)
    expected = (np.array(GRADES[grade]) - Y_NOMINAL) / Y_NOMINAL
    np.testing.assert_allclose(PAPER_GRADES.setpoints[grade], expected, rtol=0, atol=0)


def test_only_another_change_than_the_default_is_recorded():
    assert PAPER.is_default_transition and PAPER.transition_record() == {}
    assert PAPER.for_transition("C-F").for_transition("A-D").transition_record() == {}
    assert POLY.is_default_transition and POLY.transition_record() == {}
    changed = PAPER.for_transition("c-f")
    assert not changed.is_default_transition
    assert changed.transition_record() == {"transition": "C-F"}


def test_grade_a_is_the_nominal_operating_point_exactly():
    assert PAPER_GRADES.inputs["A"] == tuple(U_NOMINAL_SCALED) == PAPER.behaviour.bias
    assert np.array_equal(PAPER_GRADES.states["A"], np.zeros(10))
    assert PAPER_GRADES.setpoints["D"] == PAPER.spec.setpoint
    assert PAPER.for_transition("A-D") is PAPER and PAPER.for_transition(None) is PAPER


def test_a_to_d_built_by_the_grade_machinery_is_todays_benchmark_bit_for_bit():
    built = PAPER_GRADES.scenario(PAPER, Transition("A", "D"))
    assert built is not PAPER and built.simulator is not PAPER.simulator
    assert built.reference is PAPER.reference and built.spec == PAPER.spec
    back = PAPER.for_transition("C-F").for_transition("A-D")
    assert back.reference is PAPER.reference and back.behaviour == PAPER.behaviour
    ours = generate_dataset(built, 3, seed=7, n_steps=40).frame
    today = generate_dataset(PAPER, 3, seed=7, n_steps=40).frame
    assert ours.equals(today)


def test_grade_inputs_are_the_closest_to_nominal_that_hold_the_grade():
    gain = STEADY_STATE_GAIN * (U_MAX - U_MIN) / 2.0
    for grade in GRADES:
        u = np.array(PAPER_GRADES.inputs[grade])
        change = np.array(GRADES[grade]) - Y_NOMINAL
        free = np.linalg.pinv(gain) @ change + U_NOMINAL_SCALED
        if np.all(np.abs(free) <= 1.0):  # the minimum-norm solution is the answer
            np.testing.assert_allclose(u, free, atol=1e-12)
    # grade C is the one whose minimum-norm inputs leave the box: machine speed above its top
    change_c = np.array(GRADES["C"]) - Y_NOMINAL
    assert (np.linalg.pinv(gain) @ change_c + U_NOMINAL_SCALED)[3] > 1.0
    assert PAPER_GRADES.inputs["C"][3] == 1.0


def test_steady_state_inputs_by_hand():
    # one output, two inputs: u1 + u2 = 1; closest to 0 is (0.5, 0.5)
    gain, low = np.array([[1.0, 1.0]]), np.array([-1.0, -1.0])
    u = steady_state_inputs(gain, np.array([1.0]), np.zeros(2), low, np.array([1.0, 1.0]))
    np.testing.assert_allclose(u, [0.5, 0.5])
    # u1 <= 0.2: the closest point of the line inside the box is (0.2, 0.8)
    u = steady_state_inputs(gain, np.array([1.0]), np.zeros(2), low, np.array([0.2, 1.0]))
    np.testing.assert_allclose(u, [0.2, 0.8], atol=1e-12)
    with pytest.raises(PlantError, match="outside their bounds"):
        steady_state_inputs(gain, np.array([3.0]), np.zeros(2), low, np.array([1.0, 1.0]))
    with pytest.raises(PlantError, match="spare"):
        steady_state_inputs(np.ones((1, 3)), np.ones(1), np.zeros(3), -np.ones(3), np.ones(3))


def test_steady_state_inputs_refuse_a_gain_that_cannot_hold_the_outputs():
    # rank 1 for two outputs: [1, 0] is out of reach (the minimum-norm answer, [0.1, 0.1],
    # moves the outputs by [0.2, 0.4])
    gain = np.array([[1.0, 1.0], [2.0, 2.0]])
    for change in ([1.0, 0.0], [1.0, 2.0]):  # even a reachable change: the grade is not pinned
        with pytest.raises(PlantError, match="cannot be held") as err:
            steady_state_inputs(gain, np.array(change), np.zeros(2), -np.ones(2), np.ones(2))
        assert "\n" not in str(err.value)
    # a full-rank gain: the answer moves the outputs by exactly the change
    gain = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 2.0]])
    u = steady_state_inputs(gain, np.array([0.3, -0.2]), np.zeros(3), -np.ones(3), np.ones(3))
    np.testing.assert_allclose(gain @ u, [0.3, -0.2], atol=1e-12)


def test_a_grade_change_is_built_from_the_definition_it_is_given():
    from dataclasses import replace

    tuned = replace(PAPER.behaviour, kp=(1.0, 0.2, 0.1, 0.2))
    longer = replace(PAPER.spec, n_steps=40)
    mine = replace(PAPER, spec=longer, behaviour=tuned)
    changed = mine.for_transition("C-F")
    assert changed.behaviour.kp == tuned.kp and changed.spec.n_steps == 40
    assert changed.behaviour.bias == PAPER_GRADES.inputs["C"]
    assert changed.spec.setpoint == PAPER_GRADES.setpoints["F"]
    back = changed.for_transition("A-D")
    assert back.behaviour == mine.behaviour and back.spec == mine.spec
    assert back.reference == PAPER.reference


@pytest.mark.parametrize(("start", "target"), [("C", "F"), ("B", "A"), ("G", "E")])
def test_a_grade_change_starts_at_rest_at_its_start_grade(start, target):
    changed = PAPER.for_transition(f"{start}-{target}")
    assert changed.transition == Transition(start, target) and changed.id == PAPER.id
    assert changed.spec.setpoint == PAPER_GRADES.setpoints[target]
    assert changed.behaviour.bias == PAPER_GRADES.inputs[start]
    assert changed.reference is None  # the paper's numbers are of A -> D
    # noise-free, no initial perturbation, the start grade's inputs held: it stays at rest
    sim = changed.make_simulator(n_steps=30, x0_low=0.0, x0_high=0.0, noise_low=1.0, noise_high=1.0)
    held = ConstantPolicy(changed, list(PAPER_GRADES.inputs[start]))
    traj = run_episodes(sim, held, [np.random.default_rng(0)])
    expected = (np.array(GRADES[start]) - Y_NOMINAL) / Y_NOMINAL
    np.testing.assert_allclose(traj.observations[0], np.tile(expected, (30, 1)), atol=1e-9)
    # the reward's set-point is the target grade
    error = np.subtract(changed.spec.setpoint, expected)
    np.testing.assert_allclose(traj.errors[0, 0], error, atol=1e-9)


@pytest.mark.parametrize("label", ["C-A", "B-G"])
def test_a_grade_change_meets_the_plant_contract(label):
    check_plant(PAPER.for_transition(label))


def test_the_initial_state_is_the_start_grade_plus_the_usual_draw():
    changed = PAPER.for_transition("D-B").make_simulator()
    today = PAPER.make_simulator()
    x = changed.initial_state([np.random.default_rng(3)])[0]
    x_today = today.initial_state([np.random.default_rng(3)])[0]
    np.testing.assert_allclose(x - PAPER_GRADES.states["D"], x_today, atol=1e-12)
    # a stress test's perturbed machine keeps its grade change
    perturbed = changed.perturbed({"gain_U1": 1.1})
    assert perturbed.spec == changed.spec and perturbed.grade_change == changed.grade_change


def test_transitions_parse_and_bad_ones_are_one_line_errors():
    assert PAPER_GRADES.parse(" c-f ") == Transition("C", "F")
    assert len(PAPER_GRADES.parse_list("all")) == 42 == len(set(PAPER_GRADES.transitions()))
    assert [t.label for t in PAPER_GRADES.parse_list("A-D,C-F")] == ["A-D", "C-F"]
    for text, phrase in [
        ("A-X", "unknown grade 'X'"),
        ("D-D", "to another one"),
        ("AD", "FROM-TO"),
        ("A-B-C", "FROM-TO"),
    ]:
        with pytest.raises(PlantError, match=phrase) as err:
            PAPER.for_transition(text)
        assert "\n" not in str(err.value)
    with pytest.raises(PlantError, match="listed twice"):
        PAPER_GRADES.parse_list("A-D,C-F,A-D")
    with pytest.raises(PlantError, match="no grades"):
        POLY.for_transition("A-D")


def test_the_held_out_transitions_are_drawn_by_the_seed():
    listed = PAPER_GRADES.transitions()
    first = PAPER_GRADES.held_out(listed, 5, seed=3)
    assert first == PAPER_GRADES.held_out(listed, 5, seed=3) and len(set(first)) == 5
    assert list(first) == [t for t in listed if t in first]  # in list order
    draws = {PAPER_GRADES.held_out(listed, 5, seed=s) for s in range(6)}
    assert len(draws) > 1  # the seed matters
    assert PAPER_GRADES.held_out(listed, 0, seed=3) == ()
    with pytest.raises(PlantError, match="leaves no transition"):
        PAPER_GRADES.held_out(listed, 42, seed=3)
    with pytest.raises(PlantError, match="at least 0"):
        PAPER_GRADES.held_out(listed, -1, seed=3)


def grade_table() -> str:
    """docs/method.md §3.6's table of the grades' inputs, rendered from PAPER_GRADES."""
    lines = [
        "| grade | outputs g/m2 / % / % | U1 | U2 | U3 | U4 | physical inputs "
        "(L/min, L/min, bar, m/min) | ‖u − u_nom‖ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for grade, outputs in GRADES.items():
        u = np.array(PAPER_GRADES.inputs[grade])
        phys = _physical(u)
        shown = " / ".join(f"{v:g}" for v in outputs)
        scaled = " | ".join(f"{v:.4f}" for v in u)
        physical = f"{phys[0]:.1f}, {phys[1]:.1f}, {phys[2]:.3f}, {phys[3]:.1f}"
        distance = np.linalg.norm(u - U_NOMINAL_SCALED)
        lines.append(f"| {grade} | {shown} | {scaled} | {physical} | {distance:.4f} |")
    return "\n".join(lines)


def test_the_method_documents_the_computed_grade_inputs():
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "method.md").read_text(encoding="utf-8")
    assert grade_table() in text, "regenerate the table: python tests/plants/test_grades.py"


if __name__ == "__main__":  # print the table for docs/method.md §3.6
    print(grade_table())

"""Golden values: both simulators against an independent tight reference (``golden/``).

``golden/make_golden.py`` recomputes every value without hoflon's physics code (its own CSTR
right-hand side under ``solve_ivp`` Radau at rtol 1e-11; its own paper-machine recursion with
the matrices copied from the paper) and writes ``golden/golden_values.json``, recording the
plant version each entry was made for. These tests run hoflon's default simulators through
the lockstep batch API on the same seeds and open-loop action schedules and compare:

* CSTR (default "extrapolation" integrator): true scaled states and measurements to 1e-5
  relative. The norm, per episode and state component c, is
  ``max_k |x_k,c - ref_k,c| / max_k |ref_k,c|``: the error relative to the component's
  largest magnitude over the trajectory (the same norm as test_plants.py's integrator check;
  per-point relative errors would blow up where I, R and P start from zero). Measurements use
  their state's scale. Rewards: ``max_k |r_k - ref_k|`` and the error of the cumulative reward,
  each relative to ``|sum_k ref_k|``, to 1e-5.
* Paper machine: states and measurements to 1e-12 absolute, rewards to 1e-10 absolute.

One golden CSTR episode, ``constant_ignition`` (a reactor runaway), is held to looser,
documented tolerances on the radicals and on one step's reward (``IGNITION_STATE_RTOL`` and
``IGNITION_STEP_REWARD_RTOL`` say why); it is asserted like the others, not skipped.

A physics change therefore fails here unless the plant's ``spec.version`` is bumped, which
turns the failure into a one-line request to regenerate the golden values.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hoflon_cli.plants import paper as paper_mod
from hoflon_cli.plants.paper import PaperMachine
from hoflon_cli.plants.poly import PolyCSTR, PolyParams

GOLDEN_FILE = Path(__file__).resolve().parent / "golden" / "golden_values.json"
REGENERATE = ".venv/bin/python tests/plants/golden/make_golden.py"
GOLDEN_FORMAT = 1

CSTR_STATE_RTOL = 1e-5
"""Max state error relative to the component's largest magnitude over the trajectory."""
CSTR_REWARD_RTOL = 1e-5
"""Max per-step (and cumulative) reward error relative to |cumulative reward|."""
PAPER_STATE_ATOL = 1e-12
"""Max absolute error of the paper machine's states and scaled measurements."""
PAPER_REWARD_ATOL = 1e-10
"""Max absolute error of the paper machine's rewards."""

CSTR_COMPONENTS = ("M", "I", "R", "P", "T")

IGNITION = "constant_ignition"
"""The golden CSTR episode with a runaway: T goes 383 -> 546 K within the interval of step 13."""

IGNITION_STATE_RTOL = {"M": 1e-5, "I": 1e-5, "R": 1e-4, "P": 1e-5, "T": 1e-5}
"""State (and measurement) tolerances of the ignition episode, per component (norm as above).

Measured with the default extrapolation integrator (plant v1): R 4.73e-5, P 7.92e-6,
M 7.85e-6, T 3.93e-6, I 6.4e-7; so R gets 1e-4, just above its deviation, and the others keep
1e-5. The cause is the integrator's absolute tolerance on the radicals (``PolyParams.atol`` of
R, 1e-14 scaled, about 1e-6 of R's size), which lets the step-size control run a little loose
through the ignition: hoflon's own Radau at rtol 1e-12 agrees with the golden values to 4e-11,
and the extrapolation integrator with that atol at 1e-16 to 3.4e-7. Tightening it would change
every CSTR dataset, i.e. a plant-version bump and regenerated golden values, so v1 keeps it and
this episode documents how far it is off. (The authors' BDF, rtol 1e-6/atol 1e-8, misses this
episode's R by 5.6e-2.)
"""
IGNITION_STEP_REWARD_RTOL = 3e-4
"""Max per-step reward error of the ignition episode relative to |cumulative reward|.

Measured 1.61e-4 (step 13: the reward is paid on the runaway's measurements); 3e-4 is just
above it. The cumulative reward keeps ``CSTR_REWARD_RTOL`` (measured 1.5e-6)."""


# ---- helpers -----------------------------------------------------------------------------------
def load_golden() -> dict:
    data = json.loads(GOLDEN_FILE.read_text(encoding="utf-8"))
    assert data["format"] == GOLDEN_FORMAT, f"unknown golden format; rerun `{REGENERATE}`"
    return data["plants"]


def check_version(plant, entry: dict) -> None:
    """Fail with one line if the golden entry was made for another version of the plant."""
    spec = plant.spec
    if spec.version != entry["version"]:
        pytest.fail(
            f"plant {spec.id} is version {spec.version} but the golden values are for "
            f"version {entry['version']}: regenerate them with `{REGENERATE}`",
            pytrace=False,
        )


def expand(blocks: list) -> np.ndarray:
    """(n_steps, n_act) actions of a block schedule [[n_steps, action], ...]."""
    return np.array([a for n, a in blocks for _ in range(n)], dtype=float)


def simulate(plant, episodes: dict) -> dict[str, dict[str, np.ndarray]]:
    """Run every golden episode in one lockstep batch (one generator per episode)."""
    names = sorted(episodes)
    actions = np.stack([expand(episodes[n]["action_blocks"]) for n in names])  # (n, T, n_act)
    batch = plant.batch([np.random.default_rng(episodes[n]["seed"]) for n in names])
    states = [batch.reset_state()]
    observations = [np.array(batch.observe(), copy=True)]
    rewards = []
    for k in range(actions.shape[1]):
        result = batch.step(actions[:, k])
        states.append(np.array(batch.x, copy=True))
        observations.append(np.array(result.observation, copy=True))
        rewards.append(np.array(result.reward, copy=True))
    states_a, obs_a, rew_a = np.stack(states, 1), np.stack(observations, 1), np.stack(rewards, 1)
    return {
        name: {"states": states_a[i], "observations": obs_a[i], "rewards": rew_a[i]}
        for i, name in enumerate(names)
    }


def cstr_errors(sim: dict, ep: dict) -> dict[tuple[str, str], float]:
    """Every CSTR error measure of one episode: (kind, component or reward measure) -> value."""
    ref_x = np.array(ep["states"])
    scale = np.abs(ref_x).max(axis=0)
    scale = np.where(scale > 0.0, scale, 1e-300)  # a state that stays 0 must stay 0
    errors: dict[tuple[str, str], float] = {}
    for kind in ("states", "observations"):
        err = np.abs(sim[kind] - np.array(ep[kind])).max(axis=0) / scale
        for c, value in enumerate(err):
            errors[kind, CSTR_COMPONENTS[c]] = float(value)
    ref_r = np.array(ep["rewards"])
    total = abs(float(ref_r.sum()))
    diff = sim["rewards"] - ref_r
    errors["rewards", "per step"] = float(np.abs(diff).max()) / total
    errors["rewards", "cumulative"] = abs(float(diff.sum())) / total
    return errors


def cstr_deviations(sim: dict, episodes: dict) -> dict[str, tuple[float, str]]:
    """Worst (value, where) of each CSTR error measure (see the module docstring)."""
    worst = {"states": (0.0, ""), "observations": (0.0, ""), "rewards": (0.0, "")}
    for name, ep in episodes.items():
        for (kind, what), value in cstr_errors(sim[name], ep).items():
            if not value <= worst[kind][0]:  # NaN counts as worst
                worst[kind] = (value, f"{name}, {what}")
    return worst


def paper_deviations(sim: dict, episodes: dict) -> dict[str, tuple[float, str]]:
    """Worst (absolute value, episode) of the paper machine's states, measurements, rewards."""
    worst = {"states": (0.0, ""), "observations": (0.0, ""), "rewards": (0.0, "")}
    for name, ep in episodes.items():
        for kind in worst:
            value = float(np.abs(sim[name][kind] - np.array(ep[kind])).max())
            if not value <= worst[kind][0]:
                worst[kind] = (value, name)
    return worst


def failures(worst: dict, tolerances: dict) -> list[str]:
    return [
        f"{kind} deviate by {worst[kind][0]:.3g} ({worst[kind][1]}) > {tol:g}"
        for kind, tol in tolerances.items()
        if not worst[kind][0] <= tol
    ]


CSTR_TOLERANCES = {
    "states": CSTR_STATE_RTOL,
    "observations": CSTR_STATE_RTOL,
    "rewards": CSTR_REWARD_RTOL,
}
PAPER_TOLERANCES = {
    "states": PAPER_STATE_ATOL,
    "observations": PAPER_STATE_ATOL,
    "rewards": PAPER_REWARD_ATOL,
}


@pytest.fixture(scope="module")
def golden() -> dict:
    return load_golden()


@pytest.fixture(scope="module")
def cstr_sim(golden) -> dict:
    """hoflon's default CSTR on every golden episode (one batch, shared by the tests)."""
    return simulate(PolyCSTR(), golden["polymerization-cstr"]["episodes"])


def _assert_matches(plant, entry: dict, names, sim: dict, deviations, tolerances: dict) -> None:
    check_version(plant, entry)
    episodes = {name: entry["episodes"][name] for name in names}
    worst = deviations(sim, episodes)
    bad = failures(worst, tolerances)
    assert not bad, (
        f"plant {plant.spec.id} v{plant.spec.version} no longer reproduces its golden values: "
        + "; ".join(bad)
        + f". If the physics change is intended, bump its spec.version and run `{REGENERATE}`."
    )


# ---- tests -------------------------------------------------------------------------------------
def test_cstr_matches_golden(golden, cstr_sim):
    entry = golden["polymerization-cstr"]
    names = [n for n in sorted(entry["episodes"]) if n != IGNITION]
    assert len(names) >= 2
    _assert_matches(PolyCSTR(), entry, names, cstr_sim, cstr_deviations, CSTR_TOLERANCES)


def test_cstr_ignition_matches_golden_at_its_documented_tolerances(golden, cstr_sim):
    """The runaway episode, at ``IGNITION_STATE_RTOL`` / ``IGNITION_STEP_REWARD_RTOL``."""
    entry = golden["polymerization-cstr"]
    check_version(PolyCSTR(), entry)
    tolerances = {(kind, c): tol for kind in ("states", "observations")
                  for c, tol in IGNITION_STATE_RTOL.items()}  # fmt: skip
    tolerances["rewards", "per step"] = IGNITION_STEP_REWARD_RTOL
    tolerances["rewards", "cumulative"] = CSTR_REWARD_RTOL
    errors = cstr_errors(cstr_sim[IGNITION], entry["episodes"][IGNITION])
    assert set(errors) == set(tolerances)
    bad = [
        f"{kind} {what} deviate by {errors[kind, what]:.3g} > {tol:g}"
        for (kind, what), tol in tolerances.items()
        if not errors[kind, what] <= tol
    ]
    assert not bad, (
        f"plant polymerization-cstr v{PolyCSTR().spec.version}, episode {IGNITION}: "
        + "; ".join(bad)
        + f". If the physics change is intended, bump its spec.version and run `{REGENERATE}`."
    )
    # the looser tolerances are needed: once the integrator meets the regular ones here (say
    # after a plant-version bump that tightens its atol), drop them and test the episode with
    # the others
    stale = "the ignition episode now meets the regular tolerance; remove IGNITION_*"
    assert errors["states", "R"] > CSTR_STATE_RTOL, stale
    assert errors["rewards", "per step"] > CSTR_REWARD_RTOL, stale


def test_paper_matches_golden(golden):
    entry = golden["paper-machine"]
    sim = simulate(PaperMachine(), entry["episodes"])
    names = sorted(entry["episodes"])
    _assert_matches(PaperMachine(), entry, names, sim, paper_deviations, PAPER_TOLERANCES)


def test_cstr_golden_detects_a_physics_change(golden):
    """UA 550 -> 551 W/K must break the comparison (proves the tolerances are tight enough)."""
    entry = golden["polymerization-cstr"]
    episodes = {name: ep for name, ep in entry["episodes"].items() if name != IGNITION}
    worst = cstr_deviations(simulate(PolyCSTR(PolyParams(ua=551.0)), episodes), episodes)
    assert worst["states"][0] > 10 * CSTR_STATE_RTOL, worst
    assert worst["rewards"][0] > 10 * CSTR_REWARD_RTOL, worst


def test_paper_golden_detects_a_physics_change(golden):
    """A[4, 4] = 0.619 as printed in the paper (not the code's 0.6193) must break it."""
    entry = golden["paper-machine"]
    a = paper_mod.A_MATRIX
    original = float(a[4, 4])
    a[4, 4] = 0.619  # in place, so the simulator sees it however it refers to the matrix
    try:
        worst = paper_deviations(simulate(PaperMachine(), entry["episodes"]), entry["episodes"])
    finally:
        a[4, 4] = original
    assert worst["states"][0] > 1e3 * PAPER_STATE_ATOL, worst
    assert worst["rewards"][0] > 1e3 * PAPER_REWARD_ATOL, worst


def test_version_mismatch_is_one_clear_line(golden):
    entry = dict(golden["polymerization-cstr"])
    plant = PolyCSTR()
    entry["version"] = plant.spec.version + 1
    expected = (
        f"plant polymerization-cstr is version {plant.spec.version} but the golden values are "
        f"for version {entry['version']}: regenerate them with "
        "`.venv/bin/python tests/plants/golden/make_golden.py`"
    )
    with pytest.raises(pytest.fail.Exception) as info:
        check_version(plant, entry)
    assert str(info.value) == expected


def test_paper_matrix_checks(golden):
    """Spectral radius of A and the first row of the steady-state gain C (I - A)^-1 B."""
    a, b, c = paper_mod.A_MATRIX, paper_mod.B_MATRIX, paper_mod.C_MATRIX
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    gain = c @ np.linalg.solve(np.eye(10) - a, b)
    assert f"{rho:.3g}" == "0.953"
    # 3 significant digits: [0.397, -0.022, -26.3, -0.050] to three decimals
    assert [float(f"{v:.3g}") for v in gain[0]] == [0.397, -0.0217, -26.3, -0.0496]
    checks = golden["paper-machine"]["checks"]
    assert rho == pytest.approx(checks["spectral_radius"], rel=1e-9)
    np.testing.assert_allclose(gain, checks["steady_state_gain"], rtol=1e-9, atol=1e-12)

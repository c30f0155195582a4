"""Paper-machine grade changes, A -> D by default (Ko et al. 2003 identified LTI model).

Description:
    A discrete-time linear model of a paper machine from the headbox to the main dryer,
    identified by Ko et al. (2003): 10 deviation states, 4 manipulated and 3 controlled
    variables, 30 s sampling, no feedthrough. The task is a grade change from grade A
    (64 g/m2, 7 % ash, 9 % moisture) to grade D (102 g/m2, 17 % ash, 9 % moisture)::

        x_{k+1} = A x_k + B (u_phys,k - U_nom)
        y_phys,k = (Y_nom + C x_k) * n_k,     n_k ~ U(0.97, 1.03) per output

Action Space:
    ``Box(-1, 1, (4,))``; ``u_s = 2 (u - u_min) / (u_max - u_min) - 1``.

    | index | name | physical            | unit  | range      | nominal (scaled) |
    |-------|------|---------------------|-------|------------|------------------|
    | 0     | U1   | stock flow          | L/min | 300 - 600  | 450 (0)          |
    | 1     | U2   | filler (clay) flow  | L/min | 0 - 200    | 100 (0)          |
    | 2     | U3   | steam pressure      | bar   | 1 - 3      | 2 (0)            |
    | 3     | U4   | machine speed       | m/min | 800 - 1000 | 950 (0.5)        |

Observation Space:
    Unbounded; relative deviation from grade A, ``y_s = (y - Y_nom) / Y_nom``.

    | index | name | physical       | unit | Y_nom | set-point D (scaled) |
    |-------|------|----------------|------|-------|----------------------|
    | 0     | Y1   | basis weight   | g/m2 | 64    | 0.59375              |
    | 1     | Y2   | ash content    | %    | 7     | 1.428571             |
    | 2     | Y3   | moisture       | %    | 9     | 0                    |

Reward:
    With e = Y_sp - y_s (measured) and m_k = sum_i e_i^2:
    ``r_k = alpha (-m_k + exp(-m_k / sigma^2)) + beta_p (m_{k-1} - m_k) - lambda ||du_k||^2``,
    alpha = 10, sigma = 0.2, beta_p = 1, lambda = 0; no progress (and no move) term at k = 0.

Starting State:
    ``x_0 = x_s(i) + U(-0.1, 0.1)^10`` near the steady state x_s(i) of the start grade i
    (grade A: x_s = 0), the perturbation drawn first from the episode's generator.

Grade changes:
    ``PAPER.for_transition("C-F")`` is the machine changing from grade C to grade F: it starts
    near C's steady state, the set-point is F, and the behaviour PI works around C's inputs.
    The inputs of a grade are the scaled steady-state inputs closest to the nominal ones that
    hold its outputs inside the bounds (:data:`PAPER_GRADES`, docs/method.md §3.6).

Episode End:
    Truncated after 250 steps (125 min). Never terminated.

Version History:
    * v1: initial version (A[4,4] = 0.6193 as in the authors' code); grade changes other
      than A -> D added without changing A -> D.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hoflon_cli.plants.base import Plant, PlantSpec, SafetyLimits, Signal, params_from_dict
from hoflon_cli.plants.definition import (
    AuthorsLayout,
    FailureRule,
    LinearStateSpace,
    PIBehaviour,
    PlantDefinition,
    ReferenceTable,
)
from hoflon_cli.plants.grades import GradeTable, Transition, steady_state_inputs
from hoflon_cli.plants.loops import LoopRule
from hoflon_cli.plants.perturb import ParameterGroup
from hoflon_cli.plants.reward import ProgressProximityReward

__all__ = [
    "PAPER_SPEC",
    "PaperParams",
    "PaperMachine",
    "A_MATRIX",
    "B_MATRIX",
    "C_MATRIX",
    "U_MIN",
    "U_MAX",
    "U_NOMINAL",
    "U_NOMINAL_SCALED",
    "Y_NOMINAL",
    "GRADES",
    "STEADY_STATE_GAIN",
    "PAPER_GRADES",
    "transition_spec",
    "PAPER_PI",
    "PAPER_REWARD_NOTE",
    "PAPER",
]

A_MATRIX = np.array(
    [
        [0.676, 0.349, -0.153, -2.462, -2.182, 0.735, -0.477, -1.326, 0.201, -0.199],
        [-1.309, 2.494, -0.601, -10.70, -3.071, -0.850, -0.803, -3.458, 0.641, -0.372],
        [0.941, -1.215, 1.472, 9.160, 4.575, -3.024, 1.526, 4.882, -1.176, 0.902],
        [-0.305, 0.362, -0.132, -1.566, -0.493, -0.145, -0.079, -0.553, 0.151, -0.025],
        [-0.043, 0.077, -0.029, -0.612, 0.6193, 0.449, 0.164, -0.017, -0.098, 0.035],
        [-0.318, 0.358, -0.108, -2.318, 0.066, 0.193, -0.523, -0.131, 0.146, 0.064],
        [-0.027, 0.071, -0.021, -0.491, 0.052, 0.398, 0.542, -0.111, 0.434, -0.060],
        [0.179, -0.203, 0.024, 1.140, -0.029, -0.006, -0.046, -0.143, 0.162, 0.023],
        [0.437, -0.511, 0.161, 3.481, 0.593, 0.311, -0.526, -0.215, 0.584, 0.220],
        [0.420, -0.519, 0.174, 3.604, 0.577, 0.241, 0.102, 0.272, -0.462, 0.354],
    ]
)
"""State matrix of Ko et al. (2003), as printed in the paper except A[4, 4] = 0.6193."""

B_MATRIX = np.array(
    [
        [-5.15e-3, -1.977e-2, 7.755e-1, -1.381e-2],
        [-1.938e-2, -5.644e-2, 3.630, -5.918e-2],
        [-1.642e-2, 3.865e-2, -5.436e-1, 5.292e-2],
        [-2.95e-3, -7.79e-3, 4.429e-1, -1.406e-2],
        [7.13e-3, -8.50e-4, -6.990e-1, -4.00e-3],
        [-1.25e-2, 3.40e-4, 8.226e-1, -1.156e-2],
        [5.65e-3, 1.84e-3, -2.227e-1, -3.76e-3],
        [7.23e-3, -1.536e-2, 9.547e-1, 4.46e-3],
        [6.13e-3, 8.90e-4, 2.952e-1, 1.798e-2],
        [1.09e-3, 4.58e-3, 4.471e-2, 1.986e-2],
    ]
)
"""Input matrix (per physical input unit deviation from U_nom)."""

C_MATRIX = np.array(
    [
        [-1.742, 0.390, 0.118, 2.347, -2.043, 1.614, -0.316, 0.125, 0.037, -0.141],
        [-0.304, -0.088, -0.159, -0.141, -0.419, -0.070, 0.064, -0.355, -0.106, 0.132],
        [-0.207, 0.189, 0.002, -2.854, -0.934, 0.275, -0.256, -0.822, 0.159, -0.186],
    ]
)
"""Output matrix (physical output deviation per state)."""

U_MIN = np.array([300.0, 0.0, 1.0, 800.0])
"""Physical lower input limits [L/min, L/min, bar, m/min]."""
U_MAX = np.array([600.0, 200.0, 3.0, 1000.0])
"""Physical upper input limits."""
U_NOMINAL = np.array([450.0, 100.0, 2.0, 950.0])
"""Nominal (grade A) physical inputs."""
U_NOMINAL_SCALED = np.array([0.0, 0.0, 0.0, 0.5])
"""Nominal inputs in scaled units."""
Y_NOMINAL = np.array([64.0, 7.0, 9.0])
"""Grade A outputs [g/m2, %, %]."""

GRADES: dict[str, tuple[float, float, float]] = {
    "A": (64.0, 7.0, 9.0),
    "B": (49.0, 7.0, 8.0),
    "C": (78.0, 17.0, 9.0),
    "D": (102.0, 17.0, 9.0),
    "E": (63.0, 9.0, 9.0),
    "F": (100.0, 17.0, 9.0),
    "G": (78.5, 14.0, 9.0),
}
"""Paper grades (basis weight g/m2, ash %, moisture %) of Kao (2025)."""


def _scaled_outputs(grade: str) -> tuple[float, ...]:
    return tuple(float(v) for v in (np.array(GRADES[grade]) - Y_NOMINAL) / Y_NOMINAL)


_SETPOINT_D = _scaled_outputs("D")


_INPUTS = ("U1", "U2", "U3", "U4")


def _input_signal(name: str, desc: str, unit: str, lo: float, hi: float) -> Signal:
    return Signal(name, unit, desc, scale=(hi - lo) / 2, offset=(hi + lo) / 2, low=-1.0, high=1.0)


def _output_signal(name: str, desc: str, unit: str, nominal: float) -> Signal:
    return Signal(name, unit, desc, scale=nominal, offset=nominal)


_OBS = (
    _output_signal("Y1", "basis weight", "g/m2", 64.0),
    _output_signal("Y2", "ash content", "%", 7.0),
    _output_signal("Y3", "moisture content", "%", 9.0),
)
_ACT = (
    _input_signal("U1", "stock flow", "L/min", 300.0, 600.0),
    _input_signal("U2", "filler (clay) flow", "L/min", 0.0, 200.0),
    _input_signal("U3", "steam pressure", "bar", 1.0, 3.0),
    _input_signal("U4", "machine speed", "m/min", 800.0, 1000.0),
)
_DERIVED = (
    Signal("e1", "g/m2", "basis-weight error (set-point minus measurement)", scale=64.0),
    Signal("e2", "%", "ash-content error (set-point minus measurement)", scale=7.0),
    Signal("e3", "%", "moisture error (set-point minus measurement)", scale=9.0),
    Signal("err_metric", "-", "sum of squared scaled errors m_k"),
    Signal("int1", "-", "integrated loop error of U1 (e1, anti-windup)"),
    Signal("int2", "-", "integrated loop error of U2 (e2, anti-windup)"),
    Signal("int3", "-", "integrated loop error of U3 (e3, anti-windup)"),
    Signal("int4", "-", "integrated loop error of U4 (e1, anti-windup)"),
    Signal("reward", "-", "reward r_k"),
)
_CRITIC: tuple[str, ...] = (
    *("Y1", "Y2", "Y3", "e1", "e2", "e3"),
    *("int1", "int2", "int3", "int4", "U1", "U2", "U3", "U4"),
)

PAPER_SPEC = PlantSpec(
    id="paper-machine",
    short="paper",
    version=1,
    title="Paper-machine grade change A -> D",
    n_steps=250,
    dt_seconds=30.0,
    observations=_OBS,
    actions=_ACT,
    errors=("e1", "e2", "e3"),
    tracked=("Y1", "Y2", "Y3"),
    setpoint=_SETPOINT_D,
    integrators=("int1", "int2", "int3", "int4"),
    columns=(
        "run_id",
        "step",
        "time_min",
        "Y1",
        "Y2",
        "Y3",
        "e1",
        "e2",
        "e3",
        "err_metric",
        "int1",
        "int2",
        "int3",
        "int4",
        "U1",
        "U2",
        "U3",
        "U4",
        "reward",
    ),
    critic_features=_CRITIC,
    aae_features=_CRITIC,
    aae_features_with_integrators=_CRITIC,
    state_features=_CRITIC[:10],
    derived=_DERIVED,
)
"""The paper machine's signal and column spec."""


@dataclass(frozen=True)
class PaperParams:
    """Parameters of the paper-machine benchmark (defaults: docs/method.md §3)."""

    x0_low: float = -0.1
    """Lower bound of the uniform initial deviation state."""
    x0_high: float = 0.1
    """Upper bound of the uniform initial deviation state."""
    noise_low: float = 0.97
    """Lower bound of the multiplicative output noise."""
    noise_high: float = 1.03
    """Upper bound of the multiplicative output noise."""
    alpha: float = 10.0
    """Weight of the proximity bracket."""
    sigma: float = 0.2
    """Width of the proximity bump exp(-m / sigma^2)."""
    beta_p: float = 1.0
    """Weight of the progress term m_{k-1} - m_k."""
    move_penalty: float = 0.0
    """lambda of the move penalty ||du||^2 (the authors used 0)."""


def _matvec(mat: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(n, rows) = x @ mat.T, summed column by column in a fixed order.

    BLAS may pick a different summation order for different batch sizes; this loop keeps an
    episode's numbers bit-identical whatever the batch size.
    """
    out = np.zeros((x.shape[0], mat.shape[0]))
    for j in range(mat.shape[1]):
        out = out + x[:, j : j + 1] * mat[:, j]
    return out


_DEFAULT_TRANSITION = Transition("A", "D")

STEADY_STATE_GAIN = C_MATRIX @ np.linalg.solve(np.eye(10) - A_MATRIX, B_MATRIX)
"""G = C (I - A)^-1 B: physical output change at rest per physical input unit (§3.1)."""

_INPUT_HALF_SPAN = (U_MAX - U_MIN) / 2.0


def _grade_inputs(grade: str) -> np.ndarray:
    """Scaled inputs holding ``grade`` at rest (:func:`steady_state_inputs`, §3.6)."""
    if GRADES[grade] == tuple(Y_NOMINAL):  # the nominal grade: exactly the nominal inputs
        return U_NOMINAL_SCALED.copy()
    change = np.array(GRADES[grade]) - Y_NOMINAL
    gain = STEADY_STATE_GAIN * _INPUT_HALF_SPAN  # per scaled input unit
    return steady_state_inputs(gain, change, U_NOMINAL_SCALED, -np.ones(4), np.ones(4))


def _steady_state(u_scaled: np.ndarray) -> np.ndarray:
    """x_s = (I - A)^-1 B (u_phys - U_nom): the deviation state at rest under ``u_scaled``."""
    du = U_MIN + _INPUT_HALF_SPAN * (u_scaled + 1.0) - U_NOMINAL
    if not du.any():
        return np.zeros(10)
    return np.linalg.solve(np.eye(10) - A_MATRIX, B_MATRIX @ du)


def transition_spec(transition: Transition) -> PlantSpec:
    """The spec of a grade change: the target grade's set-point (A -> D: :data:`PAPER_SPEC`)."""
    if transition == _DEFAULT_TRANSITION:
        return PAPER_SPEC
    return replace(
        PAPER_SPEC, title=_change_title(transition), setpoint=_scaled_outputs(transition.target)
    )


def _change_title(transition: Transition) -> str:
    return f"Paper-machine grade change {transition.start} -> {transition.target}"


class PaperMachine(Plant):
    """The paper-machine grade change A -> D, or another (see the module docstring).

    Args:
        params: The benchmark's parameters.
        n_steps: Episode length (default 250).
        transition: The grade change (default A -> D): the start grade's steady state is the
            centre of the initial state, the target grade the set-point of the reward.
    """

    spec = PAPER_SPEC
    parameter_groups = (
        *(ParameterGroup(f"gain_{u}", f"gains of input {u} (a column of B)") for u in _INPUTS),
        ParameterGroup("pole_radius", "radius of every pole of A, as r ** multiplier"),
    )
    sensor_spans = (80.0 / 64.0, 20.0 / 7.0, 15.0 / 9.0)
    """Gauge ranges as relative deviations: basis weight 40–120 g/m2, ash 0–20 %, moisture 0–15 %."""
    safety = SafetyLimits(
        move_limits={"U1": 50.0, "U2": 20.0, "U3": 0.2, "U4": 10.0},
    )
    """Moves per 30 s sample a stock valve, a filler pump, the steam header and the drive take."""

    def __init__(
        self,
        params: PaperParams | None = None,
        *,
        n_steps: int | None = None,
        transition: Transition | None = None,
    ) -> None:
        self.grade_change = transition or _DEFAULT_TRANSITION
        self.spec = transition_spec(self.grade_change)
        super().__init__(params or PaperParams(), n_steps=n_steps)
        self.a_matrix = A_MATRIX
        self.b_matrix = B_MATRIX
        # the nominal model's rest state: a stress test's perturbed plant starts there too
        self.x_start = PAPER_GRADES.states[self.grade_change.start]

    def perturbed(self, multipliers: Mapping[str, float]) -> PaperMachine:
        """The machine with input gains scaled (columns of B) and pole radii raised to a power.

        ``pole_radius`` m maps every eigenvalue λ of A to λ·|λ|^(m−1): its radius becomes
        |λ|^m (a stable pole stays stable) and its angle is kept.
        """
        if self.is_nominal(multipliers):
            return self
        out = PaperMachine(self.params, n_steps=self.n_steps, transition=self.grade_change)
        gains = np.array([float(multipliers.get(f"gain_{u}", 1.0)) for u in _INPUTS])
        out.b_matrix = B_MATRIX * gains
        m = float(multipliers.get("pole_radius", 1.0))
        if m != 1.0:
            lam, vec = np.linalg.eig(A_MATRIX)
            scaled = lam * np.abs(lam) ** (m - 1.0)
            out.a_matrix = np.real(vec @ np.diag(scaled) @ np.linalg.inv(vec))
        out.multipliers = {k: float(v) for k, v in multipliers.items()}
        return out

    @classmethod
    def from_dict(
        cls,
        values: dict | None = None,
        *,
        n_steps: int | None = None,
        transition: Transition | None = None,
    ) -> PaperMachine:
        """Build from a dict of :class:`PaperParams` fields (PlantError on unknown keys)."""
        params = params_from_dict(PaperParams, "paper", values)
        return cls(params, n_steps=n_steps, transition=transition)

    def initial_state(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """``x0 = x_start + rng.uniform(x0_low, x0_high, 10)`` from each generator (first draw).

        ``x_start`` is the start grade's steady state (zero for grade A, so A -> D draws
        exactly what it always drew).
        """
        p = self.params
        return np.stack([self.x_start + rng.uniform(p.x0_low, p.x0_high, 10) for rng in rngs])

    def state_to_observation(self, x: np.ndarray) -> np.ndarray:
        """Noise-free scaled outputs ``C x / Y_nom``."""
        y_phys = Y_NOMINAL + _matvec(C_MATRIX, x)
        return (y_phys - Y_NOMINAL) / Y_NOMINAL

    def measure(self, x: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """``y_s = ((Y_nom + C x) * n - Y_nom) / Y_nom`` with ``n = rng.uniform(.97, 1.03, 3)``."""
        p = self.params
        noise = np.stack([rng.uniform(p.noise_low, p.noise_high, 3) for rng in rngs])
        y_phys = (Y_NOMINAL + _matvec(C_MATRIX, x)) * noise
        return (y_phys - Y_NOMINAL) / Y_NOMINAL

    def transition(self, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``x_{k+1} = A x_k + B (u_phys - U_nom)``."""
        u_phys = U_MIN + 0.5 * (U_MAX - U_MIN) * (actions + 1.0)
        return _matvec(self.a_matrix, x) + _matvec(self.b_matrix, u_phys - U_NOMINAL)

    @property
    def reward_function(self) -> ProgressProximityReward:
        """docs/method.md §3.4: alpha 10, sigma 0.2, beta_p 1, no progress term at k = 0."""
        p = self.params
        return ProgressProximityReward(
            alpha=p.alpha, sigma=p.sigma, beta=p.beta_p, move_weights=(p.move_penalty,)
        )


PAPER_PI = PIBehaviour(
    law="saturation-sign",
    gain_names=("Kp1", "Kp2", "Kp3", "Kp4", "Ki1", "Ki2", "Ki3", "Ki4"),
    kp=(1.5, 0.1, 0.05, 0.1),
    ki=(0.25, 0.05, 0.05, 0.01),
    kp_bands=((0.3, 0.8), (0.5, 0.8), (0.7, 1.3), (0.9, 1.1)),
    ki_bands=((0.08, 0.3), (0.1, 0.8), (0.9, 1.4), (1.0, 1.1)),
    draw_order="kp-then-ki",
    bias=tuple(float(v) for v in U_NOMINAL_SCALED),
)
"""The paper machine's four PI loops (docs/method.md §3.3): U1 <- e1, U2 <- e2, U3 <- e3,
U4 <- e1, around the nominal inputs; per-run multipliers drawn 4 Kp, then 4 Ki."""


@dataclass(frozen=True)
class _GradeChangeSimulator:
    """``simulator(params, n_steps=...)`` of a grade change (a module-level class: picklable)."""

    transition: Transition

    def __call__(self, values: dict | None = None, *, n_steps: int | None = None) -> PaperMachine:
        return PaperMachine.from_dict(values, n_steps=n_steps, transition=self.transition)


def _grade_change(definition: PlantDefinition, transition: Transition) -> PlantDefinition:
    """``definition`` on ``transition``: its spec with the target's set-point, its behaviour PI
    around the start grade's inputs, the simulator starting near the start grade.

    The paper's reported numbers are of A -> D only: another change has none.
    """
    grades = definition.grades
    assert grades is not None and definition.spec is not None and definition.behaviour is not None
    spec = replace(
        definition.spec,
        title=_change_title(transition),
        setpoint=tuple(grades.setpoints[transition.target]),
    )
    return replace(
        definition,
        spec=spec,
        behaviour=replace(definition.behaviour, bias=tuple(grades.inputs[transition.start])),
        simulator=_GradeChangeSimulator(transition),
        reference=_PAPER_REFERENCE if transition == grades.default else None,
        transition=transition,
    )


_GRADE_INPUTS = {grade: _grade_inputs(grade) for grade in GRADES}

PAPER_GRADES = GradeTable(
    outputs=GRADES,
    inputs={g: tuple(float(v) for v in u) for g, u in _GRADE_INPUTS.items()},
    states={g: _steady_state(u) for g, u in _GRADE_INPUTS.items()},
    setpoints={g: _scaled_outputs(g) for g in GRADES},
    default=_DEFAULT_TRANSITION,
    scenario=_grade_change,
)
"""The seven grades, the scaled inputs and steady states that hold them (docs/method.md §3.6)."""

PAPER_REWARD_NOTE = (
    "The paper's cumulative-reward column for the paper machine repeats the polymerization "
    "numbers digit for digit (10135 ± 1561, 10583 ± 86, 13044 ± 139), an editing error: with "
    "this benchmark's reward historical PI runs score in the hundreds. Only its RMSEs are "
    "quoted here; our reward figures stand alone."
)
"""Why the paper-machine reward column of the paper's Table 10 is not quoted."""


_PAPER_REFERENCE = ReferenceTable(
    rows={
        "historical": {"rmse_e1": (0.119, 0.011), "rmse_e2": (0.378, 0.034),
                       "rmse_e3": (0.253, 0.024), "cumulative_reward": None},
        "iql": {"rmse_e1": (0.121, 0.002), "rmse_e2": (0.380, 0.007),
                "rmse_e3": (0.300, 0.005), "cumulative_reward": None},
        "hoflon": {"rmse_e1": (0.165, 0.026), "rmse_e2": (0.338, 0.029),
                   "rmse_e3": (0.194, 0.039), "cumulative_reward": None},
    },
    note=PAPER_REWARD_NOTE,
)  # fmt: skip
"""The paper's Table 10 for the paper machine: figures of the change A -> D only."""


def _config_tables() -> dict[str, Any]:
    from hoflon_cli.config import package_defaults

    return package_defaults("paper")


def _linear_model(plant: Plant) -> LinearStateSpace:
    return LinearStateSpace(
        a=getattr(plant, "a_matrix", A_MATRIX), b=getattr(plant, "b_matrix", B_MATRIX), c=C_MATRIX, u_min=U_MIN, u_max=U_MAX,
        u_nominal=U_NOMINAL, y_nominal=Y_NOMINAL,
    )  # fmt: skip


PAPER = PlantDefinition(
    spec=PAPER_SPEC,
    loops=LoopRule(loop_map=(0, 1, 2, 0), increment=1.0, divisor=1.0, hold="on-bound"),
    reward=PaperMachine().reward_function,
    simulator=PaperMachine.from_dict,
    behaviour=PAPER_PI,
    config_tables=_config_tables,
    oracle_model=_linear_model,
    reference=_PAPER_REFERENCE,
    failure=FailureRule(
        below_median_of="pi",
        source="no fixed threshold: the paper quotes no reward for this plant, docs/method.md §7",
    ),
    authors_layout=AuthorsLayout(
        name="authors-paper",
        columns=("run", "step", "Y1", "Y2", "Y3", "U1", "U2", "U3", "U4", "e1", "e2", "e3",
                 "err_metric", "int1", "int2", "int3", "int4", "reward"),
        renames={"run": "run_id"},
        replaced={
            f"int{i}": "the authors' int columns hold each loop's integral term Ki·Σe with the "
            "run's own Ki, which the log does not record; hoflon's are the plain loop sums"
            for i in range(1, 5)
        },
        reference="docs/method.md §3.5",
    ),
    aliases=("paper",),
    grades=PAPER_GRADES,
    transition=_DEFAULT_TRANSITION,
)  # fmt: skip
"""The paper-machine grade change A -> D (``PAPER.for_transition("C-F")``: another one)."""

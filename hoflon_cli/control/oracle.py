"""The true-model oracle: model predictive control with the simulator's own model and state.

The oracle is the ceiling of the comparison, **not a strategy available on a real plant**: at
every step it reads the simulator's true state ``x_k`` (through the rollout engine's
``observe_state`` hook, see :func:`hoflon_cli.data.rollout.run_episodes`) and plans with the
plant's own equations and parameters. It maximizes the benchmark's own reward (docs/method.md §2.4 / §3.4)
over a window of future steps, within the action bounds, applies the first action and re-plans
at the next step from the new true state.

What it can and cannot foresee. The reward r_k is computed from the *measurements* y_k and
y_{k-1} (the plant's :class:`~hoflon_cli.plants.reward.ProgressProximityReward`, written once for
NumPy and CasADi); the measurement noise of future steps is unknowable, so the oracle maximizes the
noise-free reward of its predicted trajectory (the reward of ``state_to_observation`` of the
predicted states). The measurement y_k it receives enters the window's reward only through the
constant e_k of the first progress term, so it cannot change the decision; the plan is dropped
of that constant and the decision is a function of the true state, the step and the previous
action alone. Both plants have no process noise, so the predicted trajectory is the one that
happens; only the paid reward differs (by measurement noise). Consequences: on the CSTR (one
deterministic start) every episode takes the same actions, and episodes with identical planning
inputs are solved once (``dedupe``), which is exact, not an approximation. The solved plans
are kept across the lockstep chunks an oracle runs (up to :data:`MEMO_PLANS` of them), so the
second chunk of CSTR episodes on the same worker solves nothing.

Window. Action a_k moves x_{k+1} and hence r_{k+1}, ...; a_{K-1} moves no reward (with the move
penalty at zero). The window at step k holds the ``n = min(horizon, K-1-k)`` actions
a_k … a_{k+n-1} and the rewards r_{k+1} … r_{k+n} (plus the move terms of the window's actions)::

    J(a) = Σ_{j=1..n} [ α(−e_{k+j} + exp(−e_{k+j}/σ²)) + β_p(e_{k+j−1} − e_{k+j}) ]
           − Σ_{i=0..n−1} λ ‖a_{k+i} − a_{k+i−1}‖²         (e from predicted, noise-free outputs)

Planners. The plant's definition supplies the model the oracle plans with
(``oracle_model``); the planner follows from its kind.
* A linear plant (:class:`~hoflon_cli.plants.definition.LinearStateSpace`, the paper machine):
  single shooting over the whole remaining horizon. The outputs are
  affine in the stacked inputs, y = Φ x_k + c + G a (G the block-Toeplitz matrix of Markov
  parameters), so J and its exact gradient cost two matrix-vector products; L-BFGS-B keeps the
  box exactly. The first step is solved cold with continuation in σ (a wide bump first), every
  later step warm-starts from the shifted previous plan.
* A nonlinear plant with a collocation model (the CSTR's
  :class:`~hoflon_cli.plants.poly.CSTRCollocation`): receding-horizon NMPC by direct collocation (Radau IIA) in CasADi,
  solved by IPOPT with exact derivatives, piecewise-constant inputs with move blocking (a
  coarse parameterization), continuation in σ, warm start from the shifted plan. Every
  candidate plan (IPOPT's and the shifted previous one) is scored by simulating the plant's own
  integrator and the better one is kept, so the collocation model's error can never make the
  oracle take a worse plan than the one it already had.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.control.planners import (
    ORACLE_LABEL,
    ORACLE_LOG_COLUMNS,
    CollocationPlanner,
    OracleConfig,
    PlanResult,
    initial_plan,
    move_limits,
    plan_value,
    shifted_plan,
    window_length,
)
from hoflon_cli.control.shooting import ShootingPlanner
from hoflon_cli.errors import PlantError

if TYPE_CHECKING:
    from hoflon_cli.plants.base import Plant
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "OracleConfig",
    "OracleController",
    "PlanResult",
    "ShootingPlanner",
    "CollocationPlanner",
    "make_planner",
    "window_length",
    "MEMO_PLANS",
    "plan_value",
    "ORACLE_LABEL",
    "ORACLE_LOG_COLUMNS",
    "solver_name",
]


MEMO_PLANS = 4096
"""Plans an oracle keeps across its chunks (module doc); more are dropped all at once."""


def _planner_class(model: Any) -> type[ShootingPlanner] | type[CollocationPlanner]:
    from hoflon_cli.plants.definition import LinearStateSpace

    return ShootingPlanner if isinstance(model, LinearStateSpace) else CollocationPlanner


def _oracle_model(definition: PlantDefinition, plant: Plant) -> Any:
    if definition.oracle_model is None:
        raise PlantError(f"plant {definition.id} has no model for the true-model oracle")
    return definition.oracle_model(plant)


def solver_name(definition: PlantDefinition) -> str:
    """The oracle's solver for a plant, as recorded in a rollout's manifest."""
    plant = definition.make_simulator()
    return _planner_class(_oracle_model(definition, plant)).label


def make_planner(
    definition: PlantDefinition, plant: Plant, config: OracleConfig
) -> ShootingPlanner | CollocationPlanner:
    """The oracle's planner for a simulator ``plant`` (its own model and parameters)."""
    model = _oracle_model(definition, plant)
    limits = plant.safety if config.honour_limits else None
    return _planner_class(model)(plant, config, model, limits)


# ----------------------------------------------------------------------------- the policy


class OracleController:
    """The true-model oracle as a lockstep Policy (``reset``, ``observe_state``, ``act``).

    ``wants_true_state = True`` asks :func:`~hoflon_cli.data.rollout.run_episodes` to call
    ``observe_state(x, plant)`` with the batch's true states before every ``act``. Without that
    call ``act`` raises: the oracle cannot run on measurements alone.

    Args:
        plant: The plant's definition (the simulator itself arrives through ``observe_state``).
        config: Oracle settings.

    Attributes:
        features: The plant's LoopFeatures (row k's errors and integrators after ``act``).
        step_log: One dict of (n,) arrays per step (``ORACLE_LOG_COLUMNS``): the plan's
            noise-free window reward, its length, its source (0 solver, 1 shifted plan,
            2 trivial last step), the number of distinct plans solved that step, and
            ``solve_ms`` (the step's wall time shared evenly over the episodes).
    """

    name = "oracle"
    wants_true_state = True

    def __init__(self, plant: PlantDefinition, config: OracleConfig | None = None) -> None:
        spec = plant.spec
        if plant.oracle_model is None:
            raise PlantError(f"plant {plant.id} has no model for the true-model oracle")
        if len(spec.integrators) != spec.n_actions:
            raise PlantError(f"plant {spec.short}: the oracle needs one integrator per action")
        self.plant = plant
        self.spec = spec
        self.config = config if config is not None else OracleConfig()
        initial_plan(spec, self.config)  # fail early on a bad initial_plan
        self.features = plant.loop_features()
        self.low, self.high = spec.action_low, spec.action_high
        self._planners: dict[str, Any] = {}
        self._n: int | None = None
        self._state: np.ndarray | None = None
        self._plant: Plant | list[Plant] | None = None
        self._previous: np.ndarray | None = None
        self._plans: list[np.ndarray | None] = []
        self._memo: dict[bytes, PlanResult] = {}
        self.step = 0
        self.step_log: list[dict[str, np.ndarray]] = []

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_planners"] = {}  # rebuilt in the worker from the plant it is handed
        state["_memo"] = {}
        return state

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start len(rngs) episodes (draws nothing: the oracle has no random parameters)."""
        self._n = len(rngs)
        self.features.reset(self._n)
        self._previous = None
        self._plans = [None] * self._n
        self._state = None
        self.step = 0
        self.step_log = []

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters for metadata (none)."""
        return [{} for _ in range(self._n or 0)]

    def observe_state(self, x: np.ndarray, plant: Plant | list[Plant]) -> None:
        """Receive the batch's true states x_k (n, n_x) and the plant that simulates them (or
        each episode's own, perturbed, plant: the oracle plans with the model it runs on)."""
        self._state = np.array(x, dtype=np.float64, copy=True)
        self._plant = plant

    def _planner_for(self, plant: Plant) -> ShootingPlanner | CollocationPlanner:
        key = f"{plant.model_key}|{plant.n_steps}"
        if key not in self._planners:
            if len(self._planners) >= 64:  # one batch's perturbed plants at most
                self._planners.clear()
            self._planners[key] = make_planner(self.plant, plant, self.config)
        return self._planners[key]

    def act(self, observations: np.ndarray) -> np.ndarray:
        """a_k for every episode from its true state; advances the integrators."""
        if self._n is None:
            raise PlantError("OracleController.act() called before reset()")
        if self._state is None or self._plant is None:
            raise PlantError(
                "the oracle needs the true plant state: run it through run_episodes / evaluate"
            )
        observations = np.asarray(observations, dtype=np.float64)
        if observations.shape != (self._n, self.spec.n_observations):
            raise PlantError(
                f"expected observations of shape {(self._n, self.spec.n_observations)}, "
                f"got {observations.shape}"
            )
        from threadpoolctl import threadpool_limits

        plants = self._plant if isinstance(self._plant, list) else [self._plant] * self._n
        with threadpool_limits(1):  # small matrix products: threads only contend
            results, n_solved, seconds = self._plan_all(plants)
        actions = np.clip(np.stack([r.actions[0] for r in results]), self.low, self.high)
        if self.config.honour_limits and self._previous is not None:
            limit = move_limits(self.spec, plants[0].safety)
            if limit is not None:  # the rate limit a plant's MV blocks would apply
                actions = np.clip(actions, self._previous - limit, self._previous + limit)
        errors = np.asarray(self.features.errors(observations), dtype=np.float64)
        self.features.advance(errors, self.features.hold_mask(actions))
        self._plans = [r.actions for r in results]
        self._previous = actions
        self.step_log.append(
            {
                "plan_value": np.array([r.value for r in results]),
                "plan_steps": np.array([len(r.actions) for r in results], dtype=np.int64),
                "plan_source": np.array([r.source for r in results], dtype=np.int64),
                "unique_plans": np.full(self._n, n_solved, dtype=np.int64),
                "solve_ms": np.full(self._n, 1e3 * seconds / self._n),
            }
        )
        self._state = None  # the next act needs the next true state
        self.step += 1
        return actions.copy()

    def _plan_all(self, plants: list[Plant]) -> tuple[list[PlanResult], int, float]:
        """Every episode's plan (identical planning inputs solved once); (plans, solved, s)."""
        assert self._state is not None and self._n is not None
        started = time.perf_counter()
        n_window = window_length(self.step, plants[0].n_steps, self.config.horizon)
        fallback = initial_plan(self.spec, self.config)
        solved: dict[bytes, PlanResult] = {}
        results: list[PlanResult] = []
        if len(self._memo) >= MEMO_PLANS:  # episodes that never repeat (random starts)
            self._memo.clear()
        step = f"|{self.step}|{plants[0].n_steps}"
        for i in range(self._n):
            prev = None if self._previous is None else self._previous[i]
            warm = (
                None
                if self._plans[i] is None
                else shifted_plan(
                    self._plans[i], max(n_window, 1), fallback if prev is None else prev
                )
            )
            key = (
                self._key(plants[i].model_key + step, self._state[i], prev, warm)
                if self.config.dedupe
                else None
            )
            if key is not None and key in solved:
                results.append(solved[key])
                continue
            result = self._memo.get(key) if key is not None else None
            if result is None:
                result = self._planner_for(plants[i]).plan(self._state[i], self.step, prev, warm)
            if key is not None:
                solved[key] = self._memo[key] = result
            results.append(result)
        return (
            results,
            len(solved) if self.config.dedupe else self._n,
            time.perf_counter() - started,
        )

    @staticmethod
    def _key(model: str, x: np.ndarray, prev: np.ndarray | None, warm: np.ndarray | None) -> bytes:
        parts = [model.encode(), b"|", np.ascontiguousarray(x, dtype=np.float64).tobytes(), b"|"]
        parts.append(b"-" if prev is None else np.ascontiguousarray(prev).tobytes())
        parts.append(b"|")
        parts.append(b"-" if warm is None else np.ascontiguousarray(warm).tobytes())
        return b"".join(parts)

"""Product grades and grade changes: which inputs hold a grade, and the scenario of a change.

A plant with grades (the paper machine) makes one product at a time; a grade is a target for
its tracked outputs. A **grade change i → j** starts near the steady state of grade i — the
plant at rest under the inputs that hold grade i — and sets the set-point to grade j
(docs/method.md §3.6). The plant's :class:`~hoflon_cli.plants.definition.PlantDefinition`
carries a :class:`GradeTable`; ``definition.for_transition("C-F")`` is the plant on that change,
a definition like any other, so every job runs it without knowing about grades.

Grade inputs. With more inputs than tracked outputs the steady state of a grade is not unique.
:func:`steady_state_inputs` takes the scaled input closest (Euclidean, scaled units) to the
plant's nominal input among those that hold the grade's outputs exactly at steady state and lie
inside the input bounds: with one spare input the solutions form a line, and the closest point
of the line's segment inside the box is exact (no iterative solver).

Seeds. A dataset run of the default transition uses spawn key ``(r,)`` of the root seed, as
every dataset always has; run r of another transition i → j uses
``(GRADE_SPAWN_KEY, index(i), index(j), r)``, so a transition's runs are the same whatever other
transitions share its dataset. The held-out transitions of a mixed dataset are drawn from
``SeedSequence(seed, spawn_key=(HOLD_OUT_SPAWN_KEY,))``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hoflon_cli.errors import PlantError

if TYPE_CHECKING:  # pragma: no cover
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "GRADE_SPAWN_KEY",
    "HOLD_OUT_SPAWN_KEY",
    "Transition",
    "GradeTable",
    "steady_state_inputs",
]

GRADE_SPAWN_KEY = 0x67726164
"""First spawn-key entry of the runs of a non-default grade change ("grad")."""
HOLD_OUT_SPAWN_KEY = 0x686F6C64
"""Spawn key of the draw of a mixed dataset's held-out transitions ("hold")."""


@dataclass(frozen=True)
class Transition:
    """A grade change: start near grade ``start``, set-point ``target``."""

    start: str
    target: str

    @property
    def label(self) -> str:
        """``"A-D"``: how commands, columns and manifests name it."""
        return f"{self.start}-{self.target}"

    def __str__(self) -> str:
        return self.label


def steady_state_inputs(
    gain: np.ndarray, change: np.ndarray, nominal: np.ndarray, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """The scaled input closest to ``nominal`` that moves the outputs by ``change`` at rest.

    Solves ``min ||u − nominal||`` subject to ``gain (u − nominal) = change`` and
    ``low <= u <= high``. The minimum-norm solution ``nominal + pinv(gain) change`` is the
    answer when it is inside the box; otherwise, with one spare input, the solutions are the
    line ``u* + t n`` (n spans the null space of ``gain``), the box cuts it to
    ``t ∈ [t_lo, t_hi]``, and since ``u*`` is the line's point closest to ``nominal`` the answer
    is ``t = clip(0, t_lo, t_hi)``.

    Args:
        gain: (n_out, n_in) steady-state gain in scaled input units.
        change: (n_out,) output change from the nominal outputs.
        nominal: (n_in,) nominal scaled input (zero output change).
        low: (n_in,) lower input bounds; high: upper bounds.

    Raises:
        PlantError: A gain of rank below ``n_out`` (some outputs cannot be held), more than
            one spare input, or no input inside the box holds the outputs.
    """
    gain = np.asarray(gain, dtype=float)
    change = np.asarray(change, dtype=float)
    n_out, n_in = gain.shape
    rank = int(np.linalg.matrix_rank(gain))
    spare = n_in - rank
    if rank < n_out:  # some output combination no input moves: not every grade can be held
        raise PlantError(
            f"grade inputs need a steady-state gain of full row rank: rank {rank} for "
            f"{n_out} outputs, so the outputs cannot be held independently"
        )
    if spare > 1:
        raise PlantError(
            f"grade inputs need a steady-state gain with at most one spare input (got "
            f"{n_out} outputs, {n_in} inputs, {spare} spare)"
        )
    closest = nominal + np.linalg.pinv(gain) @ change
    if np.all((closest >= low) & (closest <= high)):
        return _held(gain, change, nominal, closest)
    if spare == 0:
        raise PlantError("the grade's outputs need inputs outside their bounds")
    direction = np.linalg.svd(gain)[2][-1]
    with np.errstate(divide="ignore"):
        to_low, to_high = (low - closest) / direction, (high - closest) / direction
    moving = direction != 0.0
    t_lo = np.max(np.where(direction > 0, to_low, to_high)[moving])
    t_hi = np.min(np.where(direction > 0, to_high, to_low)[moving])
    stuck_outside = ~moving & ((closest < low) | (closest > high))
    if stuck_outside.any() or t_lo > t_hi:
        raise PlantError("the grade's outputs need inputs outside their bounds")
    # the clipped point sits on a bound up to rounding: land it there exactly
    chosen = np.clip(closest + float(np.clip(0.0, t_lo, t_hi)) * direction, low, high)
    return _held(gain, change, nominal, chosen)


def _held(gain: np.ndarray, change: np.ndarray, nominal: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``u`` if it moves the outputs by ``change`` at rest (to rounding); else PlantError."""
    reached = gain @ (u - nominal)
    tolerance = 1e-9 * max(1.0, float(np.max(np.abs(change), initial=0.0)))
    if not np.allclose(reached, change, rtol=0.0, atol=tolerance):
        miss = float(np.max(np.abs(reached - change)))
        raise PlantError(f"the grade's outputs cannot be held at rest (missed by {miss:.3g})")
    return u


@dataclass(frozen=True, eq=False)
class GradeTable:
    """A plant's grades, the inputs and steady states that hold them, and its scenarios.

    Built by the plant's module; ``scenario(definition, transition)`` returns the definition
    of the plant on that grade change (set-point, starting state, the behaviour PI's operating
    point).
    """

    outputs: Mapping[str, tuple[float, ...]]
    """Grade name -> tracked outputs, physical units, in ``spec.tracked`` order."""
    inputs: Mapping[str, tuple[float, ...]]
    """Grade name -> the scaled steady-state inputs that hold it (:func:`steady_state_inputs`)."""
    states: Mapping[str, np.ndarray]
    """Grade name -> the plant's steady state under those inputs."""
    setpoints: Mapping[str, tuple[float, ...]]
    """Grade name -> its tracked outputs in scaled units (the set-point of a change to it)."""
    default: Transition
    """The plant's benchmark change (what a command runs without ``--transition``)."""
    scenario: Callable[[PlantDefinition, Transition], PlantDefinition]
    """The plant on a grade change (the plant module's builder)."""

    @property
    def names(self) -> tuple[str, ...]:
        """Grade names, in table order."""
        return tuple(self.outputs)

    def transitions(self) -> tuple[Transition, ...]:
        """Every ordered pair of two different grades, in table order (start, then target)."""
        return tuple(Transition(a, b) for a, b in itertools.permutations(self.names, 2))

    def parse(self, text: str, option: str = "--transition") -> Transition:
        """``"A-D"`` -> Transition; PlantError naming the problem in one line."""
        parts = str(text).strip().split("-")
        known = ", ".join(self.names)
        if len(parts) != 2 or not all(p.strip() for p in parts):
            raise PlantError(
                f"{option} {text!r}: give two grades as FROM-TO, e.g. {self.default.label} "
                f"(grades: {known})"
            )
        start, target = (p.strip().upper() for p in parts)
        for grade in (start, target):
            if grade not in self.outputs:
                raise PlantError(f"{option} {text!r}: unknown grade {grade!r} (grades: {known})")
        if start == target:
            raise PlantError(
                f"{option} {text!r}: a transition goes from a grade to another one, "
                f"not to {start} itself"
            )
        return Transition(start, target)

    def parse_list(self, text: str, option: str = "--transitions") -> tuple[Transition, ...]:
        """``"all"`` or a comma-separated list of FROM-TO; duplicates refused."""
        if str(text).strip().lower() == "all":
            return self.transitions()
        items = [item for item in str(text).split(",") if item.strip()]
        if not items:
            raise PlantError(f"{option} needs 'all' or a list such as A-D,C-F")
        out: list[Transition] = []
        for item in items:
            transition = self.parse(item, option)
            if transition in out:
                raise PlantError(f"{option}: {transition.label} is listed twice")
            out.append(transition)
        return tuple(out)

    def index(self, grade: str) -> int:
        """Position of a grade in the table."""
        return self.names.index(grade)

    def change_spawn_key(self, transition: Transition, run: int) -> tuple[int, ...]:
        """Spawn key of run ``run`` of a change other than the default (module docstring).

        Whether a change is the default one is the definition's to say
        (:attr:`PlantDefinition.is_default_transition`); its runs keep key ``(run,)``.
        """
        return (
            GRADE_SPAWN_KEY,
            self.index(transition.start),
            self.index(transition.target),
            int(run),
        )

    def held_out(
        self, transitions: Sequence[Transition], n_held_out: int, seed: int
    ) -> tuple[Transition, ...]:
        """``n_held_out`` of ``transitions``, drawn from the seed's hold-out stream, in list order.

        Raises:
            PlantError: A negative count, or one that leaves no transition to generate.
        """
        n = len(transitions)
        if n_held_out < 0:
            raise PlantError(f"--hold-out must be at least 0, got {n_held_out}")
        if n_held_out >= n:
            raise PlantError(
                f"--hold-out {n_held_out} leaves no transition to generate: the list has "
                f"{n} transition{'s' if n != 1 else ''}"
            )
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(HOLD_OUT_SPAWN_KEY,)))
        chosen = set(rng.choice(n, size=n_held_out, replace=False).tolist())
        return tuple(t for i, t in enumerate(transitions) if i in chosen)

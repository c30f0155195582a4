"""One object per plant: everything the rest of hoflon needs to know about it.

A :class:`PlantDefinition` joins what would otherwise be scattered across packages: the signal
spec (names, units, scaling, columns), the reward, the integrator rule, the simulator (if the
plant has one), the historical behaviour policy as data, the per-plant training and control
defaults, the model the true-model oracle plans with, the paper's reported numbers and the
layout of the authors' own log files. Built-in plants define one in their module
(``hoflon_cli.plants.poly.POLY``, ``hoflon_cli.plants.paper.PAPER``); a plant known only
through its logs gets one from its description file (``PlantDescription.definition``).

Code below the jobs layer takes a definition as an argument and reads its fields; it never
branches on a plant's name. Adding a plant means writing one module that builds a definition
and registering it (docs/architecture.md, "Adding a plant").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import Plant, PlantSpec
from hoflon_cli.plants.loops import LoopFeatures, LoopRule
from hoflon_cli.plants.reward import ProgressProximityReward

if TYPE_CHECKING:  # pragma: no cover
    from hoflon_cli.plants.grades import GradeTable, Transition

__all__ = [
    "PIBehaviour",
    "ReferenceTable",
    "FailureRule",
    "AuthorsLayout",
    "LinearStateSpace",
    "PlantDefinition",
]


@dataclass(frozen=True)
class PIBehaviour:
    """The historical behaviour policy as data: one randomly detuned PI loop per action.

    Loop i drives action i from loop error i (the plant's :class:`LoopRule` pairing). Each
    episode multiplies every base gain by an independent uniform draw from its band. The two
    laws differ in anti-windup and in the order of the output's terms (docs/method.md §2.3,
    §3.3):

    * ``"conditional-integration"``: ``u = clip(Kp·e + Ki·I + bias)``; the integrator advances
      only where the unclipped output equals the clipped one (the CSTR).
    * ``"saturation-sign"``: ``u_unsat = bias + Kp·e + Ki·I`` with the old integral; loop i
      integrates unless its output saturates in the direction its error pushes; the output is
      recomputed with the updated integral and clipped (the paper machine).
    """

    law: Literal["conditional-integration", "saturation-sign"] = "conditional-integration"
    """The PI law (see the class docstring)."""
    gain_names: tuple[str, ...] = ()
    """Names of the per-episode gain vector's entries (recorded in dataset metadata)."""
    kp: tuple[float, ...] = ()
    """Base proportional gains, one per loop."""
    ki: tuple[float, ...] = ()
    """Base integral gains, one per loop."""
    kp_bands: tuple[tuple[float, float], ...] = ()
    """Uniform band of each loop's Kp multiplier."""
    ki_bands: tuple[tuple[float, float], ...] = ()
    """Uniform band of each loop's Ki multiplier."""
    draw_order: Literal["interleaved", "kp-then-ki"] = "interleaved"
    """Layout of the gain vector and of its draws: (Kp1, Ki1, Kp2, …) or (Kp1 … Kpn, Ki1 … Kin)."""
    bias: tuple[float, ...] = ()
    """Output of each loop at zero error and integral (scaled action units)."""


@dataclass(frozen=True)
class ReferenceTable:
    """The paper's own numbers for a plant: strategy -> metric column -> (mean, std) or None."""

    rows: Mapping[str, Mapping[str, tuple[float, float] | None]] = field(default_factory=dict)
    """Per strategy, per metric column; None where the paper's figure is not quoted."""
    note: str | None = None
    """Why some figures are not quoted, shown under the table."""


@dataclass(frozen=True)
class FailureRule:
    """When an episode of the plant counts as failed (the report's "robustness of the result").

    An episode fails when its cumulative reward is below the threshold — a reward equal to the
    threshold does not fail — or is not finite. The threshold is either a fixed reward
    (``below``) or the median reward of another strategy's rollout in the same report, which
    ran the same evaluation episodes (``below_median_of``); a rule gives exactly one of them.

    Raises:
        PlantError: Both or neither of ``below`` and ``below_median_of`` are given.
    """

    below: float | None = None
    """Fixed threshold on an episode's cumulative reward."""
    below_median_of: str | None = None
    """Strategy whose rollout's median cumulative reward is the threshold (e.g. ``"pi"``)."""
    source: str = ""
    """Where the threshold comes from, quoted in the report (e.g. ``"the authors' threshold"``)."""

    def __post_init__(self) -> None:
        if (self.below is None) == (self.below_median_of is None):
            raise PlantError(
                "a failure rule gives either a fixed threshold (below) or the strategy whose "
                "median reward is the threshold (below_median_of), not both or neither"
            )


@dataclass(frozen=True)
class AuthorsLayout:
    """The CSV layout the authors' public scripts write for a built-in plant.

    ``import-data`` recognises a log in this layout by its exact header (``columns``, in order;
    a leading unnamed index column is allowed), renames the columns that differ from ours, and
    recomputes the ``replaced`` columns instead of checking them: their meaning differs from
    hoflon's (docs/method.md §8).
    """

    name: str = ""
    """Layout name, e.g. ``"authors-poly"``."""
    columns: tuple[str, ...] = ()
    """The header of the authors' files, in order."""
    renames: Mapping[str, str] = field(default_factory=dict)
    """The authors' column names that differ from ours (theirs -> ours)."""
    replaced: Mapping[str, str] = field(default_factory=dict)
    """Our columns the import recomputes instead of checking, with the reason."""
    reference: str = ""
    """Where the layout is described (docs/method.md)."""


@dataclass(frozen=True, eq=False)
class LinearStateSpace:
    """A discrete-time linear plant, as the oracle's shooting planner reads it.

    ``x_{k+1} = a x_k + b (u_phys − u_nominal)``, ``y_phys = y_nominal + c x`` (deviation
    states); scaled inputs map [−1, 1] onto [u_min, u_max], scaled outputs are relative
    deviations ``(y − y_nominal) / y_nominal``.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    u_nominal: np.ndarray
    y_nominal: np.ndarray


@dataclass(frozen=True)
class PlantDefinition:
    """Everything hoflon knows about one plant (see the module docstring)."""

    spec: PlantSpec
    """Names, units, scaling and dataset columns."""
    loops: LoopRule
    """How the integrator columns are built from the errors."""
    reward: ProgressProximityReward | None = None
    """The reward of the plant's default parameters (None: read from the log's own column)."""
    simulator: Callable[..., Plant] | None = None
    """``simulator(params: dict | None, n_steps=...) -> Plant``; None for a plant known through
    its logs only."""
    behaviour: PIBehaviour | None = None
    """The historical behaviour policy (None: the plant has no simulated history)."""
    config_tables: Callable[[], dict[str, Any]] = dict
    """Training and control defaults: the [critic]/[aae]/[iql]/[control]/[oracle]/[profiles]
    tables of ``load_config``."""
    oracle_model: Callable[[Plant], Any] | None = None
    """The model the true-model oracle plans with, built from a simulator instance (its
    parameters); None: no oracle for this plant."""
    reference: ReferenceTable | None = None
    """The paper's reported numbers (report's "the paper's table")."""
    failure: FailureRule | None = None
    """When an episode counts as failed (report's "robustness of the result"); None: the
    report counts no failed episodes for this plant."""
    authors_layout: AuthorsLayout | None = None
    """The authors' CSV layout of this plant (``import-data``)."""
    aliases: tuple[str, ...] = ()
    """Other names that select the plant (e.g. ``"poly"``)."""
    source: str = ""
    """Where a described plant's definition came from (file or artifact id), for messages."""
    grades: GradeTable | None = None
    """The plant's product grades and its grade-change scenarios (None: the plant has one
    task)."""
    transition: Transition | None = None
    """The grade change this definition runs (None for a plant without grades)."""

    @property
    def id(self) -> str:
        """The kebab-case plant id."""
        return self.spec.id

    @property
    def short(self) -> str:
        """The short CLI name."""
        return self.spec.short

    @property
    def names(self) -> tuple[str, ...]:
        """Every name that selects the plant: its id, its short name and its aliases."""
        return tuple(dict.fromkeys((self.spec.id, self.spec.short, *self.aliases)))

    @property
    def has_simulator(self) -> bool:
        """Whether the plant can be simulated (built-in plants) or only replayed (described)."""
        return self.simulator is not None

    @property
    def transition_label(self) -> str | None:
        """``"A-D"``: the grade change this definition runs; None for a plant without grades."""
        return None if self.transition is None else self.transition.label

    @property
    def is_default_transition(self) -> bool:
        """Whether this definition runs the plant's own task: no grades, or the default change.

        The one test of "is this the default change?": a dataset, a rollout, a report or a
        ``simulate`` of the default change is recorded exactly as before grades existed.
        """
        return self.grades is None or self.transition in (None, self.grades.default)

    def transition_record(self) -> dict[str, str]:
        """``{"transition": "C-F"}`` for a grade change other than the default, else ``{}``.

        What a manifest, summary or file metadata adds for the change it ran: nothing for the
        default change, so its artifacts keep the bytes they had before grades existed.
        """
        if self.is_default_transition:
            return {}
        assert self.transition is not None  # a plant with grades off its default change
        return {"transition": self.transition.label}

    def for_transition(self, text: str | None) -> PlantDefinition:
        """The plant on the grade change ``text`` (``"C-F"``); None: this definition.

        The plant's default change is the plant's own definition, unchanged.

        Raises:
            PlantError: The plant has no grades, an unknown grade, or a change to itself.
        """
        if text is None:
            return self
        if self.grades is None:
            raise PlantError(
                f"plant {self.short} has no grades: --transition is for a plant with grade "
                "changes (paper)"
            )
        transition = self.grades.parse(text)
        if transition == self.transition:
            return self
        return self.grades.scenario(self, transition)

    def loop_features(self, n: int = 1) -> LoopFeatures:
        """A fresh error/integrator builder for ``n`` episodes."""
        return LoopFeatures(self.spec, self.loops, n)

    def make_simulator(self, *, n_steps: int | None = None, **params: Any) -> Plant:
        """A fresh simulator; ``params`` override fields of its parameters.

        Raises:
            PlantError: The plant has no simulator, or an unknown parameter.
        """
        if self.simulator is None:
            raise PlantError(
                f"plant '{self.id}' is known through its logs only: it has no simulator "
                "(replay its logs with 'hoflon shadow')"
            )
        return self.simulator(params or None, n_steps=n_steps)

"""Import a plant's log (CSV or Parquet) as a validated hoflon dataset.

Two kinds of log are read:

* **A plant described by a file** (:mod:`hoflon_cli.plants.description`): the log holds the
  plant's tags in physical units. Import checks every declared column is there, that the units
  the log states agree with the description, that every value is a finite number inside its
  declared bounds, that episodes are contiguous blocks of rows, and (with a time column) that
  samples are ``dt_seconds`` apart, then scales the signals.
* **A built-in plant** (scaled units), in one of its layouts: the authors' own
  (``authors-poly``: ``run_id, time_min, A, I, R, P, T, err_P, err_T, int_err_P, int_err_T,
  u_I, u_Tc, reward``; ``authors-paper``: ``run, step, Y1, Y2, Y3, U1 … U4, e1, e2, e3,
  err_metric, int1 … int4, reward``), recognised by their exact header, or hoflon's
  (``run_id``, the measurements and the actions, any derived column optional).

Derived columns are recomputed, not required (:func:`derive`): from the measurements, the
actions, the set-points and the sampling period come the step index, the time, the errors, the
error metric, the integrators (with the rule the controller applies online, so the critic is
trained on the features the controller will build) and the reward. A derived column the log
does carry is checked against its recomputation (:func:`reconcile`); a disagreement is one line
naming the column, the run and the row, unless ``recompute`` names the column, and the
manifest records what was recomputed and why. The authors' paper-machine ``int1..int4`` hold
each loop's integral term Ki·Σe with the run's own, unlogged Ki: they are always replaced.

Units in a log. A CSV states a column's unit either in its header, ``TAG [unit]``, or in a
units row right under the header (a row in which no cell is a number). A Parquet file states it
in the column's field metadata (key ``unit``). A log that states no unit for a column is taken
to use the description's. Units are compared as written, ignoring spaces, ``^`` and ``*``, with
superscript digits read as digits (``kg/m^3`` = ``kg/m3`` = ``kg/m³``).

Rows in messages are data rows counted from 1 (the header and units row not counted); for a
CSV the file's line number follows in brackets. Every problem is one
:class:`~hoflon_cli.errors.DatasetError` line naming the column and row.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.data.logs import (
    RawLog,
    check_bounds,
    check_columns,
    check_steps,
    check_unit,
    episodes_of,
    integers,
    normalize_unit,
    numbers,
    read_log,
    run_blocks,
    unnamed,
)
from hoflon_cli.errors import DatasetError

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import PlantDefinition
    from hoflon_cli.plants.description import PlantDescription

__all__ = [
    "RawLog",
    "ImportedLog",
    "read_log",
    "normalize_unit",
    "import_log",
    "import_described",
    "import_builtin",
    "derive",
    "derived_columns",
    "reconcile",
    "layouts",
    "detect_layout",
    "RECOMPUTE_TOLERANCE",
]


@dataclass(frozen=True)
class ImportedLog:
    """A validated log turned into a dataset."""

    frame: pd.DataFrame
    """The dataset, columns exactly ``spec.columns``."""
    spec: PlantSpec
    """The plant it belongs to."""
    metadata: dict[str, Any]
    """Embedded in ``data.parquet``."""
    description: PlantDescription | None = None
    """The plant description used (None for the authors' layouts)."""
    episodes: list[dict[str, Any]] = field(default_factory=list)
    """Per run: the log's episode name, first data row, number of steps."""
    units: dict[str, str] = field(default_factory=dict)
    """Units the log stated, per checked column."""


# ------------------------------------------------------------------------------- deriving

RECOMPUTE_TOLERANCE = 1e-9
"""A logged derived column agrees with its recomputation when every value is within this
fraction of the column's largest magnitude (at least 1): the authors' floats round-trip exactly,
their arithmetic is ours up to the order of a few sums."""


def derived_columns(spec: PlantSpec) -> tuple[str, ...]:
    """The dataset columns an import recomputes: step, time, errors, metric, integrators, reward."""
    computed = {"step", "time_min", "err_metric", "reward", *spec.errors, *spec.integrators}
    return tuple(c for c in spec.columns if c in computed)


def derive(
    plant: PlantDefinition,
    observations: np.ndarray,
    actions: np.ndarray,
    blocks: Sequence[tuple[int, int]],
    logged_reward: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Every derived column of the rows of ``blocks`` (one (start, end) per episode).

    The errors are set-point minus measurement; the integrators follow the plant's loop rule as
    the controller applies it online (held while the action sits on a bound, unless the rule
    says never), so the critic is trained on the features the controller will build; the reward
    is the plant's (or the log's own column when the plant defines none).
    """
    spec, n = plant.spec, len(observations)
    errors = np.empty((n, len(spec.errors)))
    integrators = np.empty((n, len(spec.integrators)))
    steps = np.empty(n, dtype=np.int64)
    reward = np.empty(n)
    features = plant.loop_features(1)
    for start, end in blocks:
        features.reset(1)
        for row in range(start, end):
            e = features.errors(observations[row : row + 1])
            features.advance(e, features.hold_mask(actions[row : row + 1]))
            errors[row], integrators[row] = e[0], features.integrators[0]
        steps[start:end] = np.arange(end - start)
        if logged_reward is not None:
            reward[start:end] = logged_reward[start:end]
        else:
            assert plant.reward is not None  # a computed reward unless the log carries one
            reward[start:end] = plant.reward.episode(errors[start:end], actions[start:end])
    out: dict[str, np.ndarray] = {
        "step": steps,
        "time_min": np.asarray(spec.time_min(steps), dtype=np.float64),
        "reward": reward,
    }
    out.update({name: errors[:, j] for j, name in enumerate(spec.errors)})
    out.update({name: integrators[:, j] for j, name in enumerate(spec.integrators)})
    if "err_metric" in spec.columns and plant.reward is not None:
        out["err_metric"] = plant.reward.metric(errors)
    return out


@dataclass(frozen=True)
class Reconciled:
    """What became of the derived columns a log carried."""

    checked: tuple[str, ...]
    """Columns the log carried that agree with their recomputation."""
    recomputed: dict[str, str]
    """Columns the log carried that were replaced by their recomputation, with the reason."""


def reconcile(
    raw: RawLog,
    derived: dict[str, np.ndarray],
    carried: dict[str, str],
    run_of_row: np.ndarray,
    *,
    recompute: Sequence[str] = (),
    replaced: dict[str, str] | None = None,
    integrators: Sequence[str] = (),
) -> Reconciled:
    """Check each derived column a log carries against its recomputation.

    Args:
        raw: The log.
        derived: Recomputed columns (dataset names).
        carried: Dataset name -> the log's column holding it.
        run_of_row: Each data row's run (for messages).
        recompute: Columns the user asked to replace (``--recompute``), unchecked.
        replaced: Columns the layout always replaces, with the reason.
        integrators: The integrator columns (their message says why they may differ).

    Raises:
        DatasetError: A carried column that disagrees, naming the column, the run and the row.
    """
    replaced = dict(replaced or {})
    hint = " (a log's integrators may follow another anti-windup rule than the controller's)"
    checked: list[str] = []
    recomputed: dict[str, str] = {}
    for name, column in carried.items():
        if name in replaced:
            recomputed[name] = replaced[name]
            continue
        if name in recompute:
            recomputed[name] = "replaced by its recomputation on request (--recompute)"
            continue
        logged, value = numbers(raw, column, f"derived column {name}"), derived[name]
        scale = max(1.0, float(np.max(np.abs(value)))) if len(value) else 1.0
        bad = np.abs(logged - value) > RECOMPUTE_TOLERANCE * scale
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"{raw.source}: column '{column}' disagrees with its recomputation from the "
                f"measurements, actions and set-points at run {run_of_row[i]}, {raw.where(i)} "
                f"(logged {logged[i]:.10g}, recomputed {value[i]:.10g}){hint if name in integrators else ''}; "
                f"pass --recompute {name} to replace it"
            )
        checked.append(name)
    return Reconciled(tuple(checked), recomputed)


def _check_recompute(spec: PlantSpec, recompute: Sequence[str]) -> None:
    known = derived_columns(spec)
    for name in recompute:
        if name not in known:
            raise DatasetError(
                f"--recompute {name}: not a derived column of {spec.id} "
                f"(derived: {', '.join(known)})"
            )


def _metadata(spec: PlantSpec, raw: RawLog, layout: str, episodes: list, **extra: Any) -> dict:
    from hoflon_cli import __version__
    from hoflon_cli.data.io import PLAIN_SCHEMA_VERSION

    return {
        "schema_version": PLAIN_SCHEMA_VERSION,
        "hoflon_version": __version__,
        "plant_id": spec.id,
        "plant_version": spec.version,
        "plant": spec.to_dict(),
        "n_runs": len(episodes),
        "source": {"file": raw.source, "sha256": raw.sha256, "layout": layout},
        "episodes": episodes,
        **extra,
    }


def _frame(spec: PlantSpec, run_ids: np.ndarray, signals: dict, derived: dict) -> pd.DataFrame:
    columns = {"run_id": run_ids.astype(np.int64), **signals, **derived}
    return pd.DataFrame({c: columns[c] for c in spec.columns}, columns=list(spec.columns))


# ------------------------------------------------------------------------------- building


def import_described(
    raw: RawLog, description: PlantDescription, *, recompute: Sequence[str] = ()
) -> ImportedLog:
    """Validate ``raw`` against a plant description and build the dataset.

    The derived columns (errors, integrators, the reward unless the log holds it) are computed;
    a log that also carries one of them under its dataset name is checked against it.

    Raises:
        DatasetError: The first contradiction found (module docstring), in one line.
    """
    from hoflon_cli.data.io import validate_dataset

    definition = description.definition()
    spec = definition.spec
    _check_recompute(spec, recompute)
    log, reward_rule = description.log, description.reward
    needed = [(s.tag, f"signal {s.name}") for s in description.signals]
    if log.episode:
        needed.append((log.episode, "episode"))
    if log.time:
        needed.append((log.time, "time"))
    if reward_rule.form == "column":
        needed.append((reward_rule.column, "reward"))
    check_columns(raw, needed)
    units: dict[str, str] = {}
    for s in description.signals:
        check_unit(raw, s.tag, s.unit, f"signal {s.name}")
        if s.tag in raw.units:
            units[s.tag] = raw.units[s.tag]
    physical: dict[str, np.ndarray] = {}
    for s in description.signals:
        values = numbers(raw, s.tag, f"signal {s.name}")
        check_bounds(raw, s.tag, values, s)
        physical[s.name] = values
    logged_reward = (
        numbers(raw, reward_rule.column, "reward") if reward_rule.form == "column" else None
    )
    episodes = episodes_of(raw, description)
    for name, start, end in episodes:
        if end - start < log.min_steps:
            raise DatasetError(
                f"{raw.source}: episode '{name}' ({raw.where(start)}) has {end - start} row(s); "
                f"the plant description needs at least {log.min_steps}"
            )

    scaled = {s.name: s.signal().to_scaled(physical[s.name]) for s in description.signals}
    obs = np.column_stack([scaled[n] for n in spec.observation_names])
    actions = np.column_stack([scaled[n] for n in spec.action_names])
    blocks = [(start, end) for _, start, end in episodes]
    derived = derive(definition, obs, actions, blocks, logged_reward)
    run_of_row = np.empty(len(obs), dtype=np.int64)
    for run, (start, end) in enumerate(blocks):
        run_of_row[start:end] = run
    own = {c for c, _ in needed}
    carried = {c: c for c in derived_columns(spec) if c in raw.frame.columns and c not in own}
    if logged_reward is not None:
        carried.pop("reward", None)
    reconciled = reconcile(
        raw, derived, carried, run_of_row, recompute=recompute, integrators=spec.integrators
    )
    signals = {n: scaled[n] for n in (*spec.observation_names, *spec.action_names)}
    frame = validate_dataset(_frame(spec, run_of_row, signals, derived), spec, source=raw.source)
    meta_episodes = [
        {"run_id": run, "episode": name, "first_row": start + 1, "n_steps": end - start}
        for run, (name, start, end) in enumerate(episodes)
    ]
    metadata = _metadata(
        spec, raw, "description", meta_episodes,
        plant_description=description.to_dict(), policy="historian", units=units,
        checked=list(reconciled.checked), recomputed=reconciled.recomputed,
    )  # fmt: skip
    return ImportedLog(frame, spec, metadata, description, meta_episodes, units)


def layouts(plant: PlantDefinition) -> tuple[str, ...]:
    """The log layouts ``import-data`` reads for a built-in plant."""
    own = (plant.authors_layout.name,) if plant.authors_layout is not None else ()
    return (*own, "hoflon")


def detect_layout(raw: RawLog, plant: PlantDefinition, layout: str | None = None) -> str:
    """The layout of a built-in plant's log: ``layout`` if given (checked), else recognised.

    The authors' layout is recognised by its exact header; ``hoflon`` is the plant's own dataset
    columns (at least the run id, the measurements and the actions).

    Raises:
        DatasetError: An unknown layout, or a header that fits none.
    """
    names = [c for c in raw.frame.columns if not unnamed(c)]
    authors = plant.authors_layout
    if layout is not None:
        if layout not in layouts(plant):
            raise DatasetError(
                f"--layout {layout}: not a log layout of {plant.id} (its layouts: "
                f"{', '.join(layouts(plant))})"
            )
        if authors is not None and layout == authors.name and names != list(authors.columns):
            extra = [c for c in names if c not in authors.columns]
            missing = [c for c in authors.columns if c not in names]
            what = f"no column '{missing[0]}'" if missing else f"an unexpected column '{extra[0]}'"
            if not missing and not extra:
                what = "the right columns in another order"
            raise DatasetError(
                f"{raw.source} has {what} (the authors' {plant.short} layout: "
                f"{', '.join(authors.columns)})"
            )
        return layout
    if authors is not None and names == list(authors.columns):
        return authors.name
    spec = plant.spec
    needed = ["run_id", *spec.observation_names, *spec.action_names]
    missing = [c for c in needed if c not in names]
    if not missing:
        return "hoflon"
    own = f"; the authors' layout: {', '.join(authors.columns)}" if authors is not None else ""
    raise DatasetError(
        f"{raw.source} has no column '{missing[0]}': it is neither in hoflon's {plant.short} "
        f"layout (at least {', '.join(needed)}; optional {', '.join(derived_columns(spec))})"
        f"{own}"
    )


def import_builtin(
    raw: RawLog,
    plant: PlantDefinition,
    *,
    layout: str | None = None,
    recompute: Sequence[str] = (),
) -> ImportedLog:
    """Read a built-in plant's log (scaled units): the authors' layout or hoflon's own columns.

    The measurements, the actions and the run id are read; every derived column is recomputed
    (:func:`derive`) and a derived column the log carries is checked against it (or replaced:
    ``recompute``, and the columns the authors' layout always replaces). Runs are contiguous
    blocks of rows; a logged step must count 0, 1, 2 … within its run.

    Raises:
        DatasetError: The first problem, in one line naming the column, the run and the row.
    """
    from hoflon_cli.data.io import validate_dataset

    spec = plant.spec
    _check_recompute(spec, recompute)
    name = detect_layout(raw, plant, layout)
    authors = plant.authors_layout if name != "hoflon" else None
    frame = raw.frame[[c for c in raw.frame.columns if not unnamed(c)]]
    if authors is not None:
        frame = frame.rename(columns=dict(authors.renames))
    known = {"run_id", *spec.observation_names, *spec.action_names, *derived_columns(spec)}
    unexpected = [c for c in frame.columns if c not in known]
    if unexpected:
        raise DatasetError(
            f"{raw.source} has an unexpected column '{unexpected[0]}' for {spec.id} "
            f"(known: {', '.join(sorted(known))})"
        )
    raw = dataclasses.replace(raw, frame=frame)
    run_ids = integers(raw, "run_id")
    blocks = run_blocks(raw, run_ids)
    if "step" in frame.columns:
        check_steps(raw, integers(raw, "step"), run_ids, blocks)
    obs = np.column_stack([numbers(raw, c, "measurement") for c in spec.observation_names])
    actions = np.column_stack([numbers(raw, c, "action") for c in spec.action_names])
    derived = derive(plant, obs, actions, blocks)
    carried = {c: c for c in derived_columns(spec) if c in frame.columns and c != "step"}
    replaced = dict(authors.replaced) if authors is not None else {}
    reconciled = reconcile(raw, derived, carried, run_ids, recompute=recompute, replaced=replaced)
    signals = {c: obs[:, j] for j, c in enumerate(spec.observation_names)}
    signals.update({c: actions[:, j] for j, c in enumerate(spec.action_names)})
    dataset = validate_dataset(_frame(spec, run_ids, signals, derived), spec, source=raw.source)
    episodes = [
        {"run_id": int(run_ids[s]), "episode": str(int(run_ids[s])), "n_steps": e - s}
        for s, e in blocks
    ]
    metadata = _metadata(
        spec, raw, name, episodes, policy="imported", checked=list(reconciled.checked),
        recomputed=reconciled.recomputed,
    )  # fmt: skip
    return ImportedLog(dataset, spec, metadata, None, episodes, {})


def import_log(
    plant: PlantDescription | PlantDefinition,
    path: str | Path,
    *,
    layout: str | None = None,
    recompute: Sequence[str] = (),
) -> ImportedLog:
    """Read and validate a log: against a description, or in a built-in plant's layouts."""
    from hoflon_cli.plants.definition import PlantDefinition

    raw = read_log(path)
    if isinstance(plant, PlantDefinition):
        return import_builtin(raw, plant, layout=layout, recompute=recompute)
    if layout not in (None, "description"):
        raise DatasetError(f"--layout {layout}: a described plant's log follows its description")
    return import_described(raw, plant, recompute=recompute)

"""Plant descriptions: a real plant, known only through its historian logs, as a TOML file.

A description names the plant's signals (units, bounds, roles), the reward, the integrator
rule, the sampling period and how episodes are delimited in the log. It becomes a
:class:`~hoflon_cli.plants.base.PlantSpec` — the object every offline learner and the
controller consume — inside a :class:`~hoflon_cli.plants.definition.PlantDefinition` (without a
simulator) whose loop rule builds its error and integrator columns, so a described plant is
trained and advised exactly like a built-in one.

Layout (every key but the ``[plant]`` name, ``dt_seconds`` and the signals has a default)::

    [plant]
    name = "r101-reactor"        # kebab-case plant id (also its --plant name)
    title = "R-101 start-up"
    dt_seconds = 1800            # sampling period = one controller step
    horizon = 200                # nominal episode length (documentation; logs may differ)
    defaults = "poly"            # built-in plant whose [critic]/[aae]/[iql]/[control] start

    [log]
    episode = "BATCH"            # column naming the episode (each a contiguous block of rows)
    time = "TIMESTAMP"           # optional sample time, checked against dt_seconds
    time_unit = "datetime"       # "datetime" (ISO text) or numbers in "s", "min", "h"
    gap_tolerance = 0.01         # allowed relative deviation of an interval from dt_seconds
    on_gap = "error"             # "error", or "split": a gap starts a new episode
    min_steps = 2                # shorter episodes are an error

    [[signal]]                   # one table per signal, in observation/action order
    name = "P"                   # dataset column (what models see)
    tag = "R101.POLYMER"         # log column (default: name)
    role = "controlled"          # "controlled" (has a set-point), "manipulated", "measured"
    unit = "kg/m3"
    setpoint = 100.0             # physical units; controlled signals only
    scale = 100.0                # scaled = (physical - offset) / scale
    offset = 0.0
    low = 0.0                    # physical bounds: a logged value outside is an error;
    high = 1000.0                # manipulated signals must have both (the action box)
    # manipulated only: paired_with = "P" (the CV whose error its integrator sums),
    #                   integrator = "int_err_P" (column name; default int_<name>)

    [reward]
    form = "progress-proximity"  # or "column" (then: column = "TAG" of the logged reward)
    alpha = 50.0                 # r_k = α(−m_k + exp(−m_k/σ²)) + β(m_{k−1} − m_k) − λ·‖Δu_k‖²
    sigma = 0.05                 # with m_k = Σ_i w_i·e_i,k² on scaled errors
    beta = 5000.0
    move_penalty = 0.0           # λ (scaled actions)
    error_weights = [1.0, 1.0]   # w_i, one per controlled signal (default all 1)
    initial_metric = 1.0         # m_{−1}; omit it for no progress term at k = 0

    [integrators]
    increment = "seconds"        # integrate error·s ("seconds") or error·step ("steps")
    divisor = 1000.0             # logged column = integral / divisor
    hold = "on-bound"            # hold integrator i while action i sits on a bound, or "never"

    [features]
    aae = "default"              # AAE on states, errors, actions; "with_integrators" adds them

    [critic] / [aae] / [iql] / [control] / [profiles.<name>.<section>]
                                 # optional overrides of the defaults, as in configs/*.toml
    [opcua]                      # optional: the plant's OPC UA tag map for ``hoflon serve``
                                 # (the tables of hoflon_cli/live/tagmap.py, nested here)

Default scaling: a manipulated signal maps [low, high] to [0, 1]; a controlled one is scaled
by its set-point (scaled set-point 1) unless the set-point is 0; others are left as logged.
Errors are ``setpoint − measurement`` in scaled units, named ``err_<name>``.

This module is long because a description's dataclasses and the parser that checks every key
of the TOML file (one line per problem) are one schema and change together.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import PlantSpec, Signal
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.loops import LoopRule
from hoflon_cli.plants.reward import ProgressProximityReward

__all__ = [
    "ROLES",
    "SignalDescription",
    "RewardDescription",
    "IntegratorRule",
    "LogLayout",
    "PlantDescription",
    "parse_description",
    "load_description",
    "description_from_manifest",
    "PLANT_CONTROL_KEYS",
    "DESCRIPTION_KEY",
]

ROLES = ("controlled", "manipulated", "measured")
"""Signal roles: controlled variable (with set-point), manipulated variable, other state."""

PLANT_CONTROL_KEYS = ("corridor", "initial_action", "settle_after_step")
"""[control] keys shaped by one particular plant: never inherited from the ``defaults`` plant."""

_NAME = re.compile(r"^[a-z0-9][a-z0-9-]{0,63}$")
_COLUMN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = ("run_id", "step", "time_min", "reward")
_CONFIG_SECTIONS = ("critic", "aae", "iql", "control", "opcua", "profiles")  # profiles last
_TOP_KEYS = ("plant", "log", "signal", "reward", "integrators", "features", *_CONFIG_SECTIONS)


@dataclass(frozen=True)
class SignalDescription:
    """One logged signal (physical units)."""

    name: str = ""
    """Dataset column name (a Python-identifier-like name, e.g. ``P``)."""
    tag: str = ""
    """Column of the log holding it (default: ``name``)."""
    role: str = "measured"
    """One of :data:`ROLES`."""
    unit: str = ""
    """Physical unit the log must use."""
    description: str = ""
    """One-line description."""
    scale: float = 1.0
    """Physical units per scaled unit."""
    offset: float = 0.0
    """Physical value at scaled 0."""
    low: float | None = None
    """Lowest physical value the log may hold (manipulated: the action bound)."""
    high: float | None = None
    """Highest physical value the log may hold (manipulated: the action bound)."""
    setpoint: float | None = None
    """Physical set-point (controlled signals only)."""
    paired_with: str = ""
    """Manipulated signals: the controlled signal whose error its integrator sums."""
    integrator: str = ""
    """Manipulated signals: the integrator column's name."""

    def signal(self) -> Signal:
        """The plant-spec :class:`Signal` (bounds converted to scaled units)."""

        def scaled(value: float | None) -> float | None:
            return None if value is None else (value - self.offset) / self.scale

        return Signal(
            name=self.name,
            unit=self.unit,
            description=self.description or f"{self.tag} ({self.role})",
            scale=self.scale,
            offset=self.offset,
            low=scaled(self.low),
            high=scaled(self.high),
        )

    @property
    def setpoint_scaled(self) -> float:
        """The set-point in scaled units."""
        return (float(self.setpoint or 0.0) - self.offset) / self.scale


@dataclass(frozen=True)
class RewardDescription:
    """How row k's reward is obtained."""

    form: str = "progress-proximity"
    """"progress-proximity" (computed, see :class:`ProgressProximityReward`) or "column"."""
    column: str = ""
    """Log column holding the reward (form "column")."""
    alpha: float = 50.0
    """Weight α of the proximity term."""
    sigma: float = 0.05
    """Width σ of the proximity bump exp(−m/σ²)."""
    beta: float = 0.0
    """Weight β of the progress term m_{k−1} − m_k."""
    move_penalty: float = 0.0
    """Weight λ of ‖Δu_k‖² (scaled actions)."""
    error_weights: tuple[float, ...] = ()
    """w_i of m_k = Σ w_i e_i² (empty: all 1)."""
    initial_metric: float | None = None
    """m_{−1}; None: no progress term at k = 0."""


@dataclass(frozen=True)
class IntegratorRule:
    """How the integrator columns are built from the errors (one integrator per action)."""

    increment: str = "seconds"
    """"seconds" (error·s: dt_seconds per step) or "steps" (error·step: 1 per step)."""
    divisor: float = 1.0
    """The dataset column is integral / divisor."""
    hold: str = "on-bound"
    """"on-bound": integrator i is held while action i sits on a bound; "never"."""


@dataclass(frozen=True)
class LogLayout:
    """How the historian log is laid out: episodes, time stamps, gaps."""

    episode: str = ""
    """Column naming each row's episode (empty: the whole log is one episode, or gaps split)."""
    time: str = ""
    """Column of sample times (empty: rows are taken as equally spaced)."""
    time_unit: str = "datetime"
    """"datetime" (text or timestamps) or numbers in "s", "min", "h"."""
    gap_tolerance: float = 0.01
    """Allowed relative deviation of a sample interval from ``dt_seconds``."""
    on_gap: str = "error"
    """"error" (refuse the log) or "split" (a gap starts a new episode)."""
    min_steps: int = 2
    """Episodes with fewer rows are an error."""


@dataclass(frozen=True)
class PlantDescription:
    """A plant known through its logs; see the module docstring for the TOML layout."""

    name: str = ""
    """Kebab-case plant id."""
    title: str = ""
    """Human title."""
    version: int = 1
    """Description version (bump when scaling or reward change)."""
    dt_seconds: float = 1.0
    """Sampling period: one step."""
    horizon: int = 1
    """Nominal episode length in steps (informational)."""
    defaults: str = "poly"
    """Built-in plant whose training/control settings are the starting point."""
    signals: tuple[SignalDescription, ...] = ()
    """Every signal, in declaration order."""
    reward: RewardDescription = field(default_factory=RewardDescription)
    """The reward."""
    integrators: IntegratorRule = field(default_factory=IntegratorRule)
    """The integrator rule."""
    log: LogLayout = field(default_factory=LogLayout)
    """The log's layout."""
    aae_features: str = "default"
    """"default" or "with_integrators"."""
    config: Mapping[str, Any] = field(default_factory=dict)
    """The [critic]/[aae]/[iql]/[control]/[profiles] tables of the file."""
    source: str = ""
    """Where it was read from (file path or artifact id), for messages."""

    # ------------------------------------------------------------------------------- roles

    def by_role(self, role: str) -> tuple[SignalDescription, ...]:
        """The signals of one role, in declaration order."""
        return tuple(s for s in self.signals if s.role == role)

    @property
    def controlled(self) -> tuple[SignalDescription, ...]:
        """Controlled variables (with set-points)."""
        return self.by_role("controlled")

    @property
    def manipulated(self) -> tuple[SignalDescription, ...]:
        """Manipulated variables (the actions)."""
        return self.by_role("manipulated")

    @property
    def observed(self) -> tuple[SignalDescription, ...]:
        """Controlled and measured signals, in declaration order (the observation vector)."""
        return tuple(s for s in self.signals if s.role != "manipulated")

    @property
    def error_names(self) -> tuple[str, ...]:
        """Error columns, one per controlled signal."""
        return tuple(f"err_{s.name}" for s in self.controlled)

    @property
    def integrator_names(self) -> tuple[str, ...]:
        """Integrator columns, one per manipulated signal."""
        return tuple(s.integrator for s in self.manipulated)

    @property
    def loop_map(self) -> tuple[int, ...]:
        """Error index each integrator sums."""
        cvs = [s.name for s in self.controlled]
        return tuple(cvs.index(s.paired_with) for s in self.manipulated)

    @property
    def increment(self) -> float:
        """Integrator increment per unit error and step."""
        return self.dt_seconds if self.integrators.increment == "seconds" else 1.0

    # ------------------------------------------------------------------------------- spec

    def spec(self) -> PlantSpec:
        """The :class:`PlantSpec` every learner and the controller consume."""
        observations = tuple(s.signal() for s in self.observed)
        actions = tuple(s.signal() for s in self.manipulated)
        obs_names = tuple(s.name for s in observations)
        act_names = tuple(s.name for s in actions)
        errors, integrators = self.error_names, self.integrator_names
        critic = obs_names + errors + integrators + act_names
        aae = obs_names + errors + act_names
        by_name = {s.name: s for s in self.controlled}
        derived = [
            Signal(e, by_name[cv].unit, f"set-point minus {cv} (scaled)", scale=by_name[cv].scale)
            for e, cv in zip(errors, (s.name for s in self.controlled), strict=True)
        ]
        unit = "error·s" if self.integrators.increment == "seconds" else "error·step"
        if self.integrators.divisor != 1.0:
            unit = f"{unit} / {self.integrators.divisor:g}"
        for mv, name in zip(self.manipulated, integrators, strict=True):
            derived.append(Signal(name, unit, f"integral of err_{mv.paired_with} ({mv.name})"))
        derived.append(Signal("reward", "-", "reward r_k"))
        return PlantSpec(
            id=self.name,
            short=self.name,
            version=self.version,
            title=self.title or self.name,
            n_steps=self.horizon,
            dt_seconds=self.dt_seconds,
            observations=observations,
            actions=actions,
            errors=errors,
            tracked=tuple(s.name for s in self.controlled),
            setpoint=tuple(s.setpoint_scaled for s in self.controlled),
            integrators=integrators,
            columns=("run_id", "step", "time_min", *critic, "reward"),
            critic_features=critic,
            aae_features=critic if self.aae_features == "with_integrators" else aae,
            aae_features_with_integrators=critic,
            state_features=obs_names + errors + integrators,
            derived=tuple(derived),
        )

    @property
    def loop_rule(self) -> LoopRule:
        """The integrator rule of the plant's loop features."""
        return LoopRule(
            loop_map=self.loop_map,
            increment=self.increment,
            divisor=float(self.integrators.divisor),
            hold=self.integrators.hold,  # type: ignore[arg-type]
        )

    @property
    def reward_function(self) -> ProgressProximityReward | None:
        """The computed reward (None when the log carries its own reward column)."""
        rw = self.reward
        if rw.form == "column":
            return None
        return ProgressProximityReward(
            alpha=rw.alpha,
            sigma=rw.sigma,
            beta=rw.beta,
            move_weights=(rw.move_penalty,),
            error_weights=rw.error_weights,
            initial_metric=rw.initial_metric,
        )

    def definition(self) -> PlantDefinition:
        """The plant's definition: spec, loop rule, reward and defaults; no simulator."""
        return PlantDefinition(
            spec=self.spec(),
            loops=self.loop_rule,
            reward=self.reward_function,
            config_tables=self.config_tables,
            source=self.source,
        )

    def config_tables(self) -> dict[str, Any]:
        """Defaults for ``load_config``: the ``defaults`` plant's tables, then this file's.

        Only the base plant's [critic]/[aae]/[iql]/[control] tables (and their profile
        overlays) are inherited, without its plant-shaped [control] keys
        (:data:`PLANT_CONTROL_KEYS`).
        """
        from hoflon_cli.plants.registry import get_plant

        package = get_plant(self.defaults).config_tables()
        sections = _CONFIG_SECTIONS[:-1]  # the offline learners' and the controller's tables
        base = {k: copy.deepcopy(v) for k, v in package.items() if k in sections}
        profiles = package.get("profiles", {})
        if isinstance(profiles, dict):
            base["profiles"] = {
                name: {k: copy.deepcopy(v) for k, v in table.items() if k in sections}
                for name, table in profiles.items()
                if isinstance(table, dict)
            }
        control = base.get("control")
        if isinstance(control, dict):
            for key in PLANT_CONTROL_KEYS:
                control.pop(key, None)
        from hoflon_cli.config import merge_tables

        return merge_tables(base, copy.deepcopy(dict(self.config)))

    # ------------------------------------------------------------------------------- storage

    def to_dict(self) -> dict[str, Any]:
        """The TOML layout as a JSON-able dict (stored in dataset artifacts)."""

        def plain(obj: Any) -> dict[str, Any]:
            out = {}
            for key, value in vars(obj).items():
                if value is None or value == "" or value == ():
                    continue
                out[key] = list(value) if isinstance(value, tuple) else value
            return out

        return {
            "plant": {
                "name": self.name,
                "title": self.title,
                "version": self.version,
                "dt_seconds": self.dt_seconds,
                "horizon": self.horizon,
                "defaults": self.defaults,
            },
            "log": plain(self.log),
            "signal": [plain(s) for s in self.signals],
            "reward": plain(self.reward),
            "integrators": plain(self.integrators),
            "features": {"aae": self.aae_features},
            **copy.deepcopy(dict(self.config)),
        }


# ---------------------------------------------------------------------------------- parsing


class _Reader:
    """Typed access to one TOML table, every problem a one-line PlantError naming the key."""

    def __init__(self, table: Any, where: str, source: str) -> None:
        if not isinstance(table, dict):
            raise PlantError(f"{source}: [{where}] must be a table")
        self.table, self.where, self.source = table, where, source
        self.used: set[str] = set()

    def fail(self, key: str, rule: str) -> PlantError:
        return PlantError(f"{self.source}: '{key}' in [{self.where}] {rule}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = None) -> Any:
        self.used.add(key)
        if key not in self.table:
            return default
        value = self.table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if isinstance(value, bool) and bool not in kinds:
            raise self.fail(key, f"must be {' or '.join(k.__name__ for k in kinds)}, not bool")
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if not isinstance(value, kinds):
            names = " or ".join(k.__name__ for k in kinds)
            raise self.fail(key, f"must be {names}, not {type(value).__name__} {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise self.fail(key, "must be finite")
        return value

    def choice(self, key: str, options: tuple[str, ...], default: str) -> str:
        value = self.get(key, str, default)
        if value not in options:
            raise self.fail(key, f"must be one of {', '.join(options)} (got {value!r})")
        return value

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise PlantError(f"{self.source}: unknown key '{unknown[0]}' in [{self.where}]")


def _signal(table: Any, index: int, source: str) -> SignalDescription:
    r = _Reader(table, f"signal {index + 1}", source)
    name = r.get("name", str, "")
    if not name:
        raise r.fail("name", "is required")
    if not _COLUMN.match(name) or name in _RESERVED:
        raise r.fail("name", f"must be a plain column name, not {name!r}")
    r.where = f"signal '{name}'"
    role = r.choice("role", ROLES, "measured")
    low, high = r.get("low", float), r.get("high", float)
    setpoint = r.get("setpoint", float)
    if low is not None and high is not None and not low < high:
        raise r.fail("low", f"must be below high ({low:g} >= {high:g})")
    if role == "manipulated" and (low is None or high is None):
        raise r.fail("low", "and 'high' are required for a manipulated signal (its bounds)")
    if role == "controlled" and setpoint is None:
        raise r.fail("setpoint", "is required for a controlled signal")
    if role != "controlled" and setpoint is not None:
        raise r.fail("setpoint", f"is only for controlled signals (this one is {role})")
    if role == "manipulated":
        default_scale, default_offset = high - low, low
    elif role == "controlled" and setpoint:
        default_scale, default_offset = abs(setpoint), 0.0
    else:
        default_scale, default_offset = 1.0, 0.0
    scale = r.get("scale", float, default_scale)
    if not scale > 0:
        raise r.fail("scale", f"must be positive (got {scale:g})")
    paired = r.get("paired_with", str, "")
    integrator = r.get("integrator", str, "")
    if role != "manipulated" and (paired or integrator):
        raise r.fail("paired_with" if paired else "integrator", "is only for manipulated signals")
    if integrator and (not _COLUMN.match(integrator) or integrator in _RESERVED):
        raise r.fail("integrator", f"must be a plain column name, not {integrator!r}")
    signal = SignalDescription(
        name=name,
        tag=r.get("tag", str, name) or name,
        role=role,
        unit=r.get("unit", str, ""),
        description=r.get("description", str, ""),
        scale=scale,
        offset=r.get("offset", float, default_offset),
        low=low,
        high=high,
        setpoint=setpoint,
        paired_with=paired,
        integrator=integrator or (f"int_{name}" if role == "manipulated" else ""),
    )
    r.done()
    return signal


def parse_description(
    data: Mapping[str, Any], source: str = "plant description"
) -> PlantDescription:
    """Build and check a :class:`PlantDescription` from parsed TOML (or its ``to_dict``).

    Raises:
        PlantError: One line naming the file, table and key of the first problem.
    """
    from hoflon_cli.plants.registry import REGISTRY

    if not isinstance(data, Mapping):
        raise PlantError(f"{source}: a plant description must be a TOML table")
    unknown = [k for k in data if k not in _TOP_KEYS]
    if unknown:
        raise PlantError(f"{source}: unknown table '{unknown[0]}' (known: {', '.join(_TOP_KEYS)})")
    plant = _Reader(data.get("plant", {}), "plant", source)
    name = plant.get("name", str, "")
    if not name or not _NAME.match(name):
        raise plant.fail("name", f"must be a kebab-case id like 'r101-reactor' (got {name!r})")
    if name in REGISTRY:
        raise plant.fail("name", f"'{name}' is a built-in plant; choose another name")
    dt = plant.get("dt_seconds", float)
    if dt is None or not dt > 0:
        raise plant.fail("dt_seconds", "is required and must be positive")
    defaults = plant.choice("defaults", REGISTRY.short_names(), "poly")
    horizon = plant.get("horizon", int, 1)
    version = plant.get("version", int, 1)
    if horizon < 1 or version < 1:
        raise plant.fail("horizon" if horizon < 1 else "version", "must be at least 1")
    title = plant.get("title", str, "")
    plant.done()

    raw_signals = data.get("signal", [])
    if not isinstance(raw_signals, list) or not raw_signals:
        raise PlantError(f"{source}: no [[signal]] tables (the plant needs signals)")
    signals = tuple(_signal(t, i, source) for i, t in enumerate(raw_signals))
    for what in ("name", "tag", "integrator"):
        seen: set[str] = set()
        for s in signals:
            value = getattr(s, what)
            if value and value in seen:
                raise PlantError(f"{source}: two signals share the {what} '{value}'")
            seen.add(value)
    cvs = [s for s in signals if s.role == "controlled"]
    mvs = [s for s in signals if s.role == "manipulated"]
    if not cvs or not mvs:
        missing = "controlled" if not cvs else "manipulated"
        raise PlantError(f"{source}: the plant needs at least one {missing} signal")
    names = {s.name for s in signals} | {f"err_{s.name}" for s in cvs}
    fixed: list[SignalDescription] = []
    for i, mv in enumerate(mvs):
        paired = mv.paired_with or (cvs[i].name if len(cvs) == len(mvs) else "")
        if not paired:
            raise PlantError(
                f"{source}: 'paired_with' in [signal '{mv.name}'] is required when the numbers "
                "of controlled and manipulated signals differ"
            )
        if paired not in [c.name for c in cvs]:
            raise PlantError(
                f"{source}: 'paired_with' in [signal '{mv.name}'] names '{paired}', "
                "which is not a controlled signal"
            )
        if mv.integrator in names:
            raise PlantError(f"{source}: integrator name '{mv.integrator}' is already a column")
        fixed.append(SignalDescription(**{**vars(mv), "paired_with": paired}))
    lookup = {s.name: s for s in fixed}
    signals = tuple(lookup.get(s.name, s) for s in signals)

    rw = _Reader(data.get("reward", {}), "reward", source)
    form = rw.choice("form", ("progress-proximity", "column"), "progress-proximity")
    weights = rw.get("error_weights", list, [])
    if weights and (
        len(weights) != len(cvs)
        or not all(isinstance(w, int | float) and not isinstance(w, bool) for w in weights)
    ):
        raise rw.fail("error_weights", f"must be {len(cvs)} numbers (one per controlled signal)")
    reward = RewardDescription(
        form=form,
        column=rw.get("column", str, ""),
        alpha=rw.get("alpha", float, 50.0),
        sigma=rw.get("sigma", float, 0.05),
        beta=rw.get("beta", float, 0.0),
        move_penalty=rw.get("move_penalty", float, 0.0),
        error_weights=tuple(float(w) for w in weights),
        initial_metric=rw.get("initial_metric", float),
    )
    rw.done()
    if form == "column" and not reward.column:
        raise rw.fail("column", 'is required with form = "column"')
    if form == "progress-proximity" and not reward.sigma > 0:
        raise rw.fail("sigma", "must be positive")

    it = _Reader(data.get("integrators", {}), "integrators", source)
    rule = IntegratorRule(
        increment=it.choice("increment", ("seconds", "steps"), "seconds"),
        divisor=it.get("divisor", float, 1.0),
        hold=it.choice("hold", ("on-bound", "never"), "on-bound"),
    )
    it.done()
    if not rule.divisor > 0:
        raise it.fail("divisor", "must be positive")

    lg = _Reader(data.get("log", {}), "log", source)
    log = LogLayout(
        episode=lg.get("episode", str, ""),
        time=lg.get("time", str, ""),
        time_unit=lg.choice("time_unit", ("datetime", "s", "min", "h"), "datetime"),
        gap_tolerance=lg.get("gap_tolerance", float, 0.01),
        on_gap=lg.choice("on_gap", ("error", "split"), "error"),
        min_steps=lg.get("min_steps", int, 2),
    )
    lg.done()
    if log.min_steps < 1 or log.gap_tolerance < 0:
        raise lg.fail("min_steps" if log.min_steps < 1 else "gap_tolerance", "is out of range")

    ft = _Reader(data.get("features", {}), "features", source)
    aae = ft.choice("aae", ("default", "with_integrators"), "default")
    ft.done()
    config = {k: copy.deepcopy(data[k]) for k in _CONFIG_SECTIONS if k in data}
    for key, table in config.items():
        if not isinstance(table, dict):
            raise PlantError(f"{source}: [{key}] must be a table")
    return PlantDescription(
        name=name,
        title=title,
        version=version,
        dt_seconds=dt,
        horizon=horizon,
        defaults=defaults,
        signals=signals,
        reward=reward,
        integrators=rule,
        log=log,
        aae_features=aae,
        config=config,
        source=source,
    )


def load_description(path: str | Path) -> PlantDescription:
    """Read a plant description TOML file.

    Raises:
        PlantError: An unreadable file, invalid TOML, or an invalid description.
    """
    from hoflon_cli.config import read_toml
    from hoflon_cli.errors import ConfigError

    try:
        data = read_toml(path)
    except ConfigError as err:
        raise PlantError(str(err).replace("config file", "plant description")) from None
    return parse_description(data, source=Path(path).name)


# ------------------------------------------------------------------------------- storing

DESCRIPTION_KEY = "plant_description"
"""Manifest ``extra`` key under which a dataset artifact keeps the description it was imported by."""


def description_from_manifest(extra: Mapping[str, Any], source: str) -> PlantDescription | None:
    """The description a dataset artifact's manifest ``extra`` keeps, if any."""
    data = extra.get(DESCRIPTION_KEY)
    if not isinstance(data, dict):
        return None
    return parse_description(data, source=source)

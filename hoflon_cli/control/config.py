"""Settings of the online phase: objective weights, weight schedule, φ_lat space and solvers.

The ``[control]`` table of a plant's TOML fills :class:`ControlConfig`. The dataclass defaults
are the authors' polymerization settings (docs/method.md §6); per-plant values live in the TOML files.

The decision at step k is (docs/method.md §6)::

    a_k* = argmax_{a in bounds}  w_Q·Q̂(s_k, e_k, I_k, a)/q_scale − w_AE·φ_lat(s_k, a)/φ_scale
                                 − w_dU·‖a − a_{k−1}‖²

with ``q_scale = φ_scale = 1`` unless ``normalize`` is set (then the critic term is divided by
the spread of the training returns and φ_lat by a high percentile of its training values, so
that the weights are dimensionless and transfer between datasets).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from hoflon_cli.errors import ConfigError

__all__ = [
    "ControlConfig",
    "BatchedSolverConfig",
    "PortfolioConfig",
    "Weights",
    "control_config_from_dict",
]


@dataclass(frozen=True)
class Weights:
    """One weight set of the objective."""

    w_q: float = 6.0
    """Weight of the critic term Q̂."""
    w_ae: float = 0.5
    """Weight of the manifold penalty φ_lat."""
    w_du: float = 0.025
    """Weight of the move penalty ‖a − a_{k−1}‖²."""


@dataclass(frozen=True)
class BatchedSolverConfig:
    """The fast solver: batched candidate scans with shrinking local refinement.

    Every round scores one batch of candidates for all lockstep episodes with one critic
    prediction and one AAE pass. Distances are fractions of the search box [0, 1]^d (the
    warped coordinates, see ``hoflon_cli.control.solvers.ActionWarp``).
    """

    warp: Literal["critic", "none"] = "critic"
    """Search in the critic's split-threshold ranks ("critic") or in the plain box ("none")."""
    global_points: int = 48
    """Candidates spread over the whole box in round 0 (a fixed low-discrepancy set)."""
    line_radius: float = 0.5
    """Largest single-action move of the round-0 line scans through the warm start."""
    line_steps: int = 6
    """Moves per direction and action in a line scan: radius·2^−t for t = 0 … line_steps−1."""
    cloud_radii: tuple[float, ...] = (0.1, 0.02)
    """Half-widths of the round-0 clouds of joint moves around the warm start."""
    cloud_points: int = 16
    """Candidates per round-0 cloud."""
    refine_rounds: int = 8
    """Rounds of refinement around the best candidates so far."""
    refine_starts: int = 2
    """Independent refinements, started from the best round-0 candidates."""
    refine_line_steps: int = 3
    """Moves per direction and action in a refinement line scan."""
    refine_shrink: float = 0.25
    """Factor applied to an action's line radius after a round without improvement along it."""
    refine_cloud_points: int = 4
    """Joint moves per refinement round (within the current line radii)."""
    line_rounds: int = 2
    """Rounds of exact line searches after refinement: each action in turn moves to the best
    cell along it, with Q̂ at every critic cell of the line read from the trees at once
    (``hoflon_cli.control.lines``; XGBoost critics only, 0 turns it off)."""
    line_from_previous: bool = False
    """Also run the line searches from a_{k−1} (where the authors' Powell starts), keeping the
    better of the two ends."""
    polish_rounds: int = 8
    """Final rounds inside the winner's critic cell (AAE only; needs the critic's knots)."""
    polish_steps: int = 2
    """Moves per direction and action in a polish round."""
    pattern_seed: int = 0
    """Seed of the fixed candidate pattern (the pattern is the same at every step)."""


@dataclass(frozen=True)
class PortfolioConfig:
    """The authors' derivative-free portfolio (docs/method.md §6), evaluating one candidate at a time."""

    methods: tuple[str, ...] = ("nelder-mead", "powell", "direct")
    """Solvers run in turn: any of "nelder-mead", "powell", "direct"."""
    maxiter: int = 250
    """Iteration limit of Nelder–Mead and Powell."""
    powell_bounded: bool = True
    """Pass the action box to Powell (poly) or run it unbounded and clip (paper)."""
    clip_during_search: bool = False
    """Clip every candidate before evaluating it (paper) rather than only the results (poly)."""
    direct_maxiter: int = 40
    """Iteration limit of DIRECT."""
    direct_eps: float = 0.1
    """DIRECT's eps (minimal improvement for a rectangle to be potentially optimal)."""


_SOLVERS = ("batched", "portfolio")


@dataclass(frozen=True)
class ControlConfig:
    """Online HOFLON controller settings (defaults: the authors' poly code, docs/method.md §6)."""

    w_q: float = 6.0
    """Transient weight of the critic term."""
    w_ae: float = 0.5
    """Transient weight of the manifold penalty φ_lat."""
    w_du: float = 0.025
    """Transient weight of the move penalty ‖a − a_{k−1}‖²."""
    kappa: float = 0.0
    """κ of the critic term μ − κσ with a critic ensemble (``[critic] members``): how many of
    the members' standard deviations are taken off their mean (0: the mean; a single critic
    has σ = 0, so κ changes nothing there)."""
    settled_w_q: float | None = None
    """Critic weight once settled (None: same as ``w_q``)."""
    settled_w_ae: float | None = None
    """Manifold weight once settled (None: same as ``w_ae``)."""
    settled_w_du: float | None = None
    """Move weight once settled (None: same as ``w_du``)."""
    corridor: tuple[float, ...] = ()
    """Settling corridor: |error_i| thresholds in scaled units, one per error (empty: none)."""
    corridor_steps: int = 4
    """Consecutive steps inside the corridor before the settled weights apply."""
    corridor_inclusive: bool = False
    """Inside means |e_i| <= threshold (True) or |e_i| < threshold (False)."""
    settle_after_step: int = -1
    """Settled weights also apply at every step k > this value (-1: never by time)."""
    latch: bool = True
    """Once settled, stay settled for the rest of the episode (else re-checked every step)."""
    phi_space: Literal["raw", "scaled"] = "raw"
    """Where φ_lat is measured: the dataset's own units ("raw") or the AAE's [-1, 1] space."""
    normalize: bool = False
    """Divide Q̂ by the training-return spread and φ_lat by its training percentile."""
    phi_percentile: float = 95.0
    """Percentile of the training φ_lat used as its scale when ``normalize`` is set."""
    initial_action: tuple[float, ...] = ()
    """a_{−1}: warm start and move reference at k = 0 (empty: the middle of the box)."""
    warm_start: bool = True
    """Search around a_{k−1} (True) or always around ``initial_action`` (False)."""
    solver: Literal["batched", "portfolio"] = "batched"
    """Decision-time optimiser: the fast batched search or the authors' portfolio."""
    critic_backend: Literal["compiled", "xgboost"] = "compiled"
    """How an XGBoost critic is evaluated: "compiled" (its trees reduced once per step to their
    action splits and walked in numba, ``hoflon_cli.control.trees``) or "xgboost"
    (``inplace_predict`` on full rows). Both give bit-identical values, hence the same actions;
    "compiled" is several times faster."""
    manifold_pass: Literal["torch", "numpy"] = "torch"
    """How the AAE scores φ_lat (``hoflon_cli.learn.aae_scoring``): "torch" calls the kernels of
    its networks directly (their values bit for bit, hence the actions of the module calls) and
    "numpy" runs in NumPy float32 without torch in the process (equal to float32 rounding, which
    now and then moves an action by ≈ 1e-5: docs/benchmarks.md)."""
    batched: BatchedSolverConfig = field(default_factory=BatchedSolverConfig)
    """Settings of the batched solver."""
    portfolio: PortfolioConfig = field(default_factory=PortfolioConfig)
    """Settings of the portfolio solver."""

    def __post_init__(self) -> None:
        if self.solver not in _SOLVERS:
            raise ConfigError(f"unknown solver '{self.solver}' (known: {', '.join(_SOLVERS)})")
        if self.critic_backend not in ("compiled", "xgboost"):
            raise ConfigError(
                f"critic_backend must be 'compiled' or 'xgboost', got {self.critic_backend!r}"
            )
        if self.manifold_pass not in ("torch", "numpy"):
            raise ConfigError(
                f"manifold_pass must be 'torch' or 'numpy', got {self.manifold_pass!r}"
            )
        if self.phi_space not in ("raw", "scaled"):
            raise ConfigError(f"phi_space must be 'raw' or 'scaled', got {self.phi_space!r}")
        for name in ("w_q", "w_ae", "w_du", "kappa", "settled_w_q", "settled_w_ae", "settled_w_du"):
            value = getattr(self, name)
            if value is not None and not value >= 0.0:  # also refuses NaN
                raise ConfigError(
                    f"invalid value for '{name}': {value} (must be >= 0) in [control]"
                )
        if self.corridor_steps < 1:
            raise ConfigError(f"corridor_steps must be at least 1, got {self.corridor_steps}")
        if not 0.0 < self.phi_percentile <= 100.0:
            raise ConfigError(f"phi_percentile must be in (0, 100], got {self.phi_percentile}")
        unknown = [
            m for m in self.portfolio.methods if m not in ("nelder-mead", "powell", "direct")
        ]
        if unknown:
            raise ConfigError(f"unknown portfolio method '{unknown[0]}' in [control.portfolio]")
        b = self.batched
        counts = (
            b.polish_rounds,
            b.polish_steps,
            b.global_points,
            b.line_steps,
            b.refine_line_steps,
            b.cloud_points,
            b.refine_rounds,
            b.line_rounds,
        )
        if min(counts) < 0:
            raise ConfigError("batched solver counts must not be negative")
        if b.warp not in ("critic", "none"):
            raise ConfigError(f"warp must be 'critic' or 'none', got {b.warp!r}")
        if b.refine_cloud_points < 0 or not 0 < b.refine_shrink <= 1 or b.line_radius <= 0:
            raise ConfigError("batched solver needs refine_shrink in (0, 1] and line_radius > 0")

    @property
    def exact_lines(self) -> bool:
        """Whether the solver runs exact line searches (the objective must read the trees)."""
        b = self.batched
        return self.solver == "batched" and b.warp == "critic" and b.line_rounds > 0

    @property
    def transient(self) -> Weights:
        """Weights applied until the process settles."""
        return Weights(self.w_q, self.w_ae, self.w_du)

    @property
    def settled(self) -> Weights:
        """Weights applied once the process is settled (tighten_weights)."""

        def pick(value: float | None, fallback: float) -> float:
            return fallback if value is None else value

        return Weights(
            pick(self.settled_w_q, self.w_q),
            pick(self.settled_w_ae, self.w_ae),
            pick(self.settled_w_du, self.w_du),
        )


def control_config_from_dict(data: dict) -> ControlConfig:
    """Rebuild a :class:`ControlConfig` from ``config_to_dict`` output (e.g. a manifest).

    ``None`` values (settled weights equal to the transient ones) are dropped first, since a
    TOML/typed layer cannot hold them; so are the settings of the retired cell walk
    (``walk_rounds``, ``walk_steps``: always off) that older manifests carry.
    """
    from hoflon_cli.config import config_from_dict

    values = {k: v for k, v in data.items() if v is not None}
    if isinstance(values.get("batched"), dict):
        values["batched"] = {
            k: v for k, v in values["batched"].items() if k not in _RETIRED_BATCHED_KEYS
        }
    return config_from_dict(ControlConfig, values, "saved control config")


_RETIRED_BATCHED_KEYS = ("walk_rounds", "walk_steps")

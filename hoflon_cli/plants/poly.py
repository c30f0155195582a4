"""Polymerization CSTR start-up (free-radical solution polymerization, lumped radicals).

Description:
    A jacketed, liquid-full CSTR (V = 1 m3) is fed monomer (100 kg/h), solvent (80 kg/h) and
    initiator (f_I, manipulated) at 350 K; the jacket coolant temperature T_c is manipulated.
    Initiator decomposes into radicals, radicals propagate monomer into polymer and terminate
    bimolecularly; the reaction is strongly exothermic. The start-up task drives the polymer
    concentration from 0 to 100 kg/m3 while holding the reactor at 350 K. States
    x = [M, I, R, P, T] (kg/m3, kg/m3, mol/m3, kg/m3, K)::

        F = (f_I + W_M + W_S) / (rho 3600),  D = F / V,  k(T) = A exp(-E / (R_g T))
        r_d = k_d I / MW_I,  r_p = k_p R M / MW_M,  r_t = k_t R^2
        dM/dt = W_M / (3600 V) - D M - r_p MW_M
        dI/dt = f_I / (3600 V) - D I - r_d MW_I
        dR/dt = 2 r_d - 2 r_t
        dP/dt = r_p MW_M - D P
        dT/dt = [dH r_p V - UA (T - T_c) + rho Cp F (T_f - T)] / (rho Cp V)

    Each 1800 s interval is integrated with the actions held (zero-order hold) on the scaled
    state. ``integrator="bdf"`` is the reference (``solve_ivp`` BDF, rtol 1e-6, atol 1e-8);
    the default ``"extrapolation"`` is a linearly implicit Euler extrapolation method (analytic
    Jacobian, per-episode adaptive step), compiled (``poly_kernel``), far faster and tighter;
    ``"extrapolation-numpy"`` is the same method in NumPy, vectorised over episodes, its
    bit-for-bit reference.

Action Space:
    ``Box(0, 1, (2,))``.

    | index | name | physical              | unit | range     |
    |-------|------|-----------------------|------|-----------|
    | 0     | u_I  | initiator feed f_I    | kg/h | 0 - 2.5   |
    | 1     | u_Tc | coolant temperature   | K    | 280 - 400 |

Observation Space:
    Unbounded; the scaled state plus Gaussian noise, 1-sigma [0.02, 0, 0, 0.005, 0.0005714].

    | index | name | physical            | unit  | scale |
    |-------|------|---------------------|-------|-------|
    | 0     | M    | monomer conc.       | kg/m3 | 100   |
    | 1     | I    | initiator conc.     | kg/m3 | 100   |
    | 2     | R    | lumped radicals     | mol/m3| 100   |
    | 3     | P    | polymer conc.       | kg/m3 | 100   |
    | 4     | T    | reactor temperature | K     | 350   |

Reward:
    ``e_k = (P_k - 1)^2 + (T_k - 1)^2`` on scaled measurements, ``e_{-1} = 1``;
    ``r_k = alpha (-e_k + exp(-e_k / sigma^2)) + beta_p (e_{k-1} - e_k) - lambda_I du_I^2
    - lambda_Tc du_Tc^2`` with alpha = 50, sigma = 0.05, beta_p = 5000, lambda = 0 (no move
    term at k = 0).

Starting State:
    Deterministic: M at its no-reaction steady state W_M rho / (W_M + W_S) = 555.56 kg/m3,
    I = R = P = 0, T = 350 K. Episodes differ only in measurement noise (and policy).

Episode End:
    Truncated after 200 steps of 30 min (100 h). Never terminated.

Version History:
    * v1: initial version (UA = 550 W/K, T_c in [280, 400] K as in the authors' code).

This module is long because it keeps the CSTR in one place: its equations (for NumPy and
CasADi), the specialised stiff integrator, the spec, the simulator, the oracle's model and the
plant definition; a change to the physics is a change to this file (and to the plant's version).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants import poly_kernel
from hoflon_cli.plants.base import Plant, PlantSpec, SafetyLimits, Signal, params_from_dict
from hoflon_cli.plants.definition import (
    AuthorsLayout,
    FailureRule,
    PIBehaviour,
    PlantDefinition,
    ReferenceTable,
)
from hoflon_cli.plants.loops import LoopRule
from hoflon_cli.plants.perturb import ParameterGroup
from hoflon_cli.plants.reward import ProgressProximityReward

__all__ = [
    "POLY_SPEC",
    "PolyParams",
    "PolyCSTR",
    "STATE_SCALE",
    "INTEGRATORS",
    "rhs",
    "derivatives",
    "jacobian",
    "scaled_rhs",
    "initial_state",
    "actions_to_physical",
    "integrate_interval",
    "CSTRCollocation",
    "POLY_PI",
    "POLY",
]

STATE_SCALE = np.array([100.0, 100.0, 100.0, 100.0, 350.0])
"""Physical units per scaled unit of [M, I, R, P, T]."""

INTEGRATORS = ("extrapolation", "extrapolation-numpy", "bdf", "radau")
"""Selectable interval integrators ("extrapolation-numpy": the default's NumPy reference, the
same states bit for bit, slower)."""

_OBS = (
    Signal("M", "kg/m3", "monomer concentration", scale=100.0),
    Signal("I", "kg/m3", "initiator concentration", scale=100.0),
    Signal("R", "mol/m3", "lumped radical concentration", scale=100.0),
    Signal("P", "kg/m3", "polymer concentration", scale=100.0),
    Signal("T", "K", "reactor temperature", scale=350.0),
)
_ACT = (
    Signal("u_I", "kg/h", "initiator mass feed f_I", scale=2.5, low=0.0, high=1.0),
    Signal("u_Tc", "K", "coolant temperature T_c", scale=120.0, offset=280.0, low=0.0, high=1.0),
)
_DERIVED = (
    Signal("err_P", "kg/m3", "polymer error 1 - P (scaled)", scale=100.0),
    Signal("err_T", "K", "temperature error 1 - T (scaled)", scale=350.0),
    Signal("int_err_P", "1000 s", "integral of err_P in error*s / 1000 (anti-windup)"),
    Signal("int_err_T", "1000 s", "integral of err_T in error*s / 1000 (anti-windup)"),
    Signal("reward", "-", "reward r_k"),
)
_CRITIC = ("M", "I", "R", "P", "T", "err_P", "err_T", "int_err_P", "int_err_T", "u_I", "u_Tc")

POLY_SPEC = PlantSpec(
    id="polymerization-cstr",
    short="poly",
    version=1,
    title="Polymerization CSTR start-up",
    n_steps=200,
    dt_seconds=1800.0,
    observations=_OBS,
    actions=_ACT,
    errors=("err_P", "err_T"),
    tracked=("P", "T"),
    setpoint=(1.0, 1.0),
    integrators=("int_err_P", "int_err_T"),
    columns=(
        "run_id",
        "step",
        "time_min",
        "M",
        "I",
        "R",
        "P",
        "T",
        "err_P",
        "err_T",
        "int_err_P",
        "int_err_T",
        "u_I",
        "u_Tc",
        "reward",
    ),
    critic_features=_CRITIC,
    aae_features=("M", "I", "R", "P", "T", "err_P", "err_T", "u_I", "u_Tc"),
    aae_features_with_integrators=_CRITIC,
    state_features=_CRITIC[:9],
    derived=_DERIVED,
)
"""The polymerization CSTR's signal and column spec."""


@dataclass(frozen=True)
class PolyParams:
    """Physics, noise, reward and integrator parameters (defaults: docs/method.md §2)."""

    gas_constant: float = 8.314
    """R_g [J/mol/K]."""
    density: float = 1000.0
    """rho [kg/m3]."""
    heat_capacity: float = 2000.0
    """Cp [J/kg/K]."""
    ua: float = 550.0
    """Jacket UA [W/K] (the authors' code; the paper's table says 500)."""
    volume: float = 1.0
    """Reactor volume V [m3]."""
    monomer_feed: float = 100.0
    """W_M [kg/h]."""
    solvent_feed: float = 80.0
    """W_S [kg/h]."""
    feed_temperature: float = 350.0
    """T_f [K]."""
    mw_monomer: float = 0.100
    """MW_M [kg/mol]."""
    mw_initiator: float = 0.165
    """MW_I [kg/mol]."""
    a_d: float = 1e9
    """Initiator decomposition pre-exponential [1/s]."""
    e_d: float = 125_000.0
    """Decomposition activation energy [J/mol]."""
    a_p: float = 4e4
    """Propagation pre-exponential [m3/mol/s]."""
    e_p: float = 25_000.0
    """Propagation activation energy [J/mol]."""
    a_t: float = 1e6
    """Termination pre-exponential [m3/mol/s]."""
    e_t: float = 15_000.0
    """Termination activation energy [J/mol]."""
    heat_of_reaction: float = 100_000.0
    """Heat released per mol of monomer propagated [J/mol]."""
    f_i_max: float = 2.5
    """Initiator feed at u_I = 1 [kg/h]."""
    t_c_min: float = 280.0
    """Coolant temperature at u_Tc = 0 [K]."""
    t_c_max: float = 400.0
    """Coolant temperature at u_Tc = 1 [K]."""
    initial_temperature: float = 350.0
    """T at the start of every episode [K]."""
    noise_std: tuple[float, float, float, float, float] = (0.02, 0.0, 0.0, 0.005, 0.0005714)
    """1-sigma Gaussian measurement noise on scaled [M, I, R, P, T]."""
    alpha: float = 50.0
    """Weight of the proximity bracket."""
    sigma: float = 0.05
    """Width of the proximity bump exp(-e / sigma^2)."""
    beta_p: float = 5000.0
    """Weight of the progress term e_{k-1} - e_k."""
    initial_error: float = 1.0
    """e_{-1}, the error of the true initial state."""
    lambda_i: float = 0.0
    """Move penalty on du_I^2 (the authors used 0)."""
    lambda_tc: float = 0.0
    """Move penalty on du_Tc^2 (the authors used 0)."""
    integrator: str = "extrapolation"
    """Interval integrator: "extrapolation" (fast default, compiled), "extrapolation-numpy" (its
    NumPy reference), "bdf" (the authors' reference) or "radau"."""
    ivp_rtol: float = 1e-6
    """rtol of the solve_ivp integrators ("bdf", "radau")."""
    ivp_atol: float = 1e-8
    """atol of the solve_ivp integrators (scaled state)."""
    rtol: float = 1e-8
    """Relative tolerance of the extrapolation integrator."""
    atol: tuple[float, float, float, float, float] = (1e-8, 1e-10, 1e-14, 1e-8, 1e-8)
    """Absolute tolerances of the extrapolation integrator on scaled [M, I, R, P, T] (R is
    ~1e-8 scaled, so 1e-14 asks for ~1e-6 relative on the radicals)."""
    order: int = 5
    """Extrapolation columns (order of accuracy) of the extrapolation integrator."""
    first_step: float = 60.0
    """Initial trial step of the extrapolation integrator in each interval [s]."""


# ---------------------------------------------------------------------------------------------
# Pure physics (physical units, time in seconds). Components along the first axis, so x may be
# (5,) or (5, n) for n episodes.
# ---------------------------------------------------------------------------------------------
def _rates(
    temperature: Any, p: PolyParams, exp: Callable[[Any], Any] = np.exp
) -> tuple[Any, Any, Any]:
    """Arrhenius constants ``k = A exp(-E / (R_g T))`` for decomposition, propagation, termination."""
    inv_rt = 1.0 / (p.gas_constant * temperature)
    return (
        p.a_d * exp(-p.e_d * inv_rt),
        p.a_p * exp(-p.e_p * inv_rt),
        p.a_t * exp(-p.e_t * inv_rt),
    )


def derivatives(x: Any, u: Any, params: PolyParams, exp: Callable[[Any], Any] = np.exp) -> list:
    """dM/dt, dI/dt, dR/dt, dP/dt, dT/dt of the physical state (module docstring equations).

    Written once for any array-like algebra: numpy arrays here, CasADi symbols in the oracle
    (pass ``casadi.exp``), so the simulator and the oracle's model are the same equations.

    Args:
        x: physical state [M, I, R, P, T] (indexable along its first axis).
        u: physical inputs [f_I kg/h, T_c K].
        params: plant parameters.
        exp: the exponential of that algebra.
    """
    p = params
    m, i, r, poly, temp = x[0], x[1], x[2], x[3], x[4]
    f_i, t_c = u[0], u[1]
    k_d, k_p, k_t = _rates(temp, p, exp)
    flow = (f_i + p.monomer_feed + p.solvent_feed) / (p.density * 3600.0)
    dil = flow / p.volume
    prop = k_p * r * m  # r_p * MW_M [kg/m3/s]
    decomp = k_d * i  # r_d * MW_I [kg/m3/s]
    rho_cp_v = p.density * p.heat_capacity * p.volume
    return [
        p.monomer_feed / (3600.0 * p.volume) - dil * m - prop,
        f_i / (3600.0 * p.volume) - dil * i - decomp,
        2.0 * decomp / p.mw_initiator - 2.0 * k_t * r * r,
        prop - dil * poly,
        (
            p.heat_of_reaction * (prop / p.mw_monomer) * p.volume
            - p.ua * (temp - t_c)
            + p.density * p.heat_capacity * flow * (p.feed_temperature - temp)
        )
        / rho_cp_v,
    ]


def rhs(t: float, x: np.ndarray, u: np.ndarray, params: PolyParams) -> np.ndarray:
    """Time derivative of the physical state x = [M, I, R, P, T] (module docstring equations).

    Args:
        t: time [s] (unused; the plant is autonomous for constant inputs).
        x: physical state, shape (5,) or (5, n).
        u: physical inputs [f_I kg/h, T_c K], shape (2,) or (2, n).
        params: plant parameters.
    """
    return np.stack(derivatives(x, u, params))


def jacobian(t: float, x: np.ndarray, u: np.ndarray, params: PolyParams) -> np.ndarray:
    """Analytic Jacobian d rhs / d x of the physical state, shape (5, 5) or (5, 5, n)."""
    p = params
    m, i, r, temp = x[0], x[1], x[2], x[4]
    k_d, k_p, k_t = _rates(temp, p)
    inv_rt2 = 1.0 / (p.gas_constant * temp * temp)
    dk_d, dk_p, dk_t = k_d * p.e_d * inv_rt2, k_p * p.e_p * inv_rt2, k_t * p.e_t * inv_rt2
    dil = (u[0] + p.monomer_feed + p.solvent_feed) / (p.density * 3600.0) / p.volume
    heat = p.heat_of_reaction / (p.mw_monomer * p.density * p.heat_capacity)
    zero = np.zeros_like(m)
    return np.array(
        [
            [-dil - k_p * r, zero, -k_p * m, zero, -dk_p * r * m],
            [zero, -dil - k_d, zero, zero, -dk_d * i],
            [zero, zero + 2.0 * k_d / p.mw_initiator, -4.0 * k_t * r, zero, 2.0 * dk_d * i / p.mw_initiator - 2.0 * dk_t * r * r],
            [k_p * r, zero, k_p * m, zero - dil, dk_p * r * m],
            [heat * k_p * r, zero, heat * k_p * m, zero, heat * dk_p * r * m - p.ua / (p.density * p.heat_capacity * p.volume) - dil],
        ]
    )  # fmt: skip


def actions_to_physical(actions: np.ndarray, params: PolyParams) -> np.ndarray:
    """Scaled actions (..., 2) -> physical [f_I kg/h, T_c K] (..., 2)."""
    a = np.asarray(actions, dtype=float)
    return np.stack(
        [
            params.f_i_max * a[..., 0],
            params.t_c_min + (params.t_c_max - params.t_c_min) * a[..., 1],
        ],
        axis=-1,
    )


def scaled_rhs(t: float, xs: np.ndarray, u: np.ndarray, params: PolyParams) -> np.ndarray:
    """Derivative of the scaled state ``xs = x / STATE_SCALE`` (u physical)."""
    shape = (5,) + (1,) * (np.ndim(xs) - 1)
    scale = STATE_SCALE.reshape(shape)
    return rhs(t, xs * scale, u, params) / scale


def initial_state(params: PolyParams) -> np.ndarray:
    """Scaled start state: M0 = W_M rho / (W_M + W_S), I = R = P = 0, T = T_0."""
    m0 = params.monomer_feed * params.density / (params.monomer_feed + params.solvent_feed)
    x = np.array([m0, 0.0, 0.0, 0.0, params.initial_temperature])
    return x / STATE_SCALE


# ---------------------------------------------------------------------------------------------
# Extrapolation integrator: linearly implicit Euler + Aitken-Neville extrapolation (harmonic
# step numbers 1, 2, ..., K), Jacobian at the start of each step, per-episode step control.
# State in structure-of-arrays form (5, n): every operation is elementwise over episodes, so
# an episode's result does not depend on which other episodes share the batch. This NumPy form
# is the reference; the default runs the same arithmetic compiled (``poly_kernel``).
# ---------------------------------------------------------------------------------------------
def _episode_constants(p: PolyParams) -> dict[str, float]:
    """The scaled ODE's constants that no episode's inputs change (``_System`` and the kernel)."""
    rho_cp_v = p.density * p.heat_capacity * p.volume
    return {
        "feed_m": p.monomer_feed / (3600.0 * p.volume) / 100.0,
        "flow_denominator": p.density * 3600.0,
        "initiator_denominator": 3600.0 * p.volume,
        "ua_term": p.ua / rho_cp_v,
        "heat": p.heat_of_reaction / (p.mw_monomer * p.density * p.heat_capacity),
    }


class _System:
    """The scaled ODE of n episodes with fixed physical inputs; arrays (5, n) / (n,)."""

    def __init__(self, u_phys: np.ndarray, p: PolyParams) -> None:
        self.p = p
        k = _episode_constants(p)
        self.f_i = np.ascontiguousarray(u_phys[:, 0])
        self.t_c = np.ascontiguousarray(u_phys[:, 1])
        self.dil = (self.f_i + p.monomer_feed + p.solvent_feed) / k["flow_denominator"] / p.volume
        self.feed_m = k["feed_m"]
        self.feed_i = self.f_i / k["initiator_denominator"] / 100.0
        self.ua_term = k["ua_term"]
        self.heat = k["heat"]

    def rates(self, t_scaled: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _rates(t_scaled * 350.0, self.p)

    def f(self, x: list[np.ndarray]) -> list[np.ndarray]:
        """Scaled derivative, component by component."""
        p = self.p
        m, i, r, poly, temp = (c * s for c, s in zip(x, STATE_SCALE, strict=True))
        k_d, k_p, k_t = _rates(temp, p)
        prop = k_p * r * m
        decomp = k_d * i
        dm = self.feed_m - (self.dil * m + prop) / 100.0
        di = self.feed_i - (self.dil * i + decomp) / 100.0
        dr = (2.0 * decomp / p.mw_initiator - 2.0 * k_t * r * r) / 100.0
        dp = (prop - self.dil * poly) / 100.0
        dt = (
            self.heat * prop
            - self.ua_term * (temp - self.t_c)
            + self.dil * (p.feed_temperature - temp)
        ) / 350.0
        return [dm, di, dr, dp, dt]

    def jac(self, x: list[np.ndarray]) -> dict[str, np.ndarray]:
        """Non-zero entries of the scaled Jacobian ``J_s[i, j] = J[i, j] s_j / s_i``."""
        p = self.p
        m, i, r, temp = x[0] * 100.0, x[1] * 100.0, x[2] * 100.0, x[4] * 350.0
        k_d, k_p, k_t = _rates(temp, p)
        inv_rt2 = 1.0 / (p.gas_constant * temp * temp)
        dk_d, dk_p, dk_t = k_d * p.e_d * inv_rt2, k_p * p.e_p * inv_rt2, k_t * p.e_t * inv_rt2
        to_c = 350.0 / 100.0  # s_T / s_conc
        return {
            "MM": -self.dil - k_p * r,
            "MR": -k_p * m,
            "MT": -dk_p * r * m * to_c,
            "II": -self.dil - k_d,
            "IT": -dk_d * i * to_c,
            "RI": 2.0 * k_d / p.mw_initiator,
            "RR": -4.0 * k_t * r,
            "RT": (2.0 * dk_d * i / p.mw_initiator - 2.0 * dk_t * r * r) * to_c,
            "PM": k_p * r,
            "PR": k_p * m,
            "PP": -self.dil,
            "PT": dk_p * r * m * to_c,
            "TM": self.heat * k_p * r / to_c,
            "TR": self.heat * k_p * m / to_c,
            "TT": self.heat * dk_p * r * m - self.ua_term - self.dil,
        }


class _Factor:
    """Elimination of ``(I - h J) z = b`` for the CSTR's sparsity, in the order I, M, R, T, P.

    The pivots of I, M and R are ``1 + h (positive)`` >= 1, and P enters no other equation,
    so no pivoting is needed: the last pivot vanishes only if the matrix is singular.
    """

    def __init__(self, jac: dict[str, np.ndarray], h: np.ndarray) -> None:
        a = {k: -h * v for k, v in jac.items()}
        for d in ("MM", "II", "RR", "PP", "TT"):
            a[d] = 1.0 + a[d]
        self.a = a
        self.ri = a["RI"] / a["II"]
        self.rt = a["RT"] - self.ri * a["IT"]
        self.tm = a["TM"] / a["MM"]
        self.tr = a["TR"] - self.tm * a["MR"]
        self.tt = a["TT"] - self.tm * a["MT"]
        self.tr_rr = self.tr / a["RR"]
        self.tt = self.tt - self.tr_rr * self.rt

    def solve(self, b: list[np.ndarray]) -> list[np.ndarray]:
        a = self.a
        b_m, b_i, b_r, b_p, b_t = b
        b_r = b_r - self.ri * b_i
        b_t = b_t - self.tm * b_m
        b_t = b_t - self.tr_rr * b_r
        z_t = b_t / self.tt
        z_r = (b_r - self.rt * z_t) / a["RR"]
        z_m = (b_m - a["MR"] * z_r - a["MT"] * z_t) / a["MM"]
        z_i = (b_i - a["IT"] * z_t) / a["II"]
        z_p = (b_p - a["PM"] * z_m - a["PR"] * z_r - a["PT"] * z_t) / a["PP"]
        return [z_m, z_i, z_r, z_p, z_t]


def _extrapolation_step(
    system: _System, x: list[np.ndarray], h: np.ndarray, order: int
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """One extrapolated step of size h (n,); returns (solution, error estimate)."""
    jac = system.jac(x)
    table: list[list[list[np.ndarray]]] = []
    for j in range(1, order + 1):
        sub = h / j
        factor = _Factor(jac, sub)
        y = list(x)
        for _ in range(j):
            dy = factor.solve([sub * c for c in system.f(y)])
            y = [a + b for a, b in zip(y, dy, strict=True)]
        row = [y]
        for k in range(1, j):
            prev, prev_row = row[k - 1], table[j - 2][k - 1]
            ratio = j / (j - k) - 1.0
            row.append([a + (a - b) / ratio for a, b in zip(prev, prev_row, strict=True)])
        table.append(row)
    best, lower = table[-1][-1], table[-1][-2]
    return best, [a - b for a, b in zip(best, lower, strict=True)]


def _integrate_extrapolation(
    xs: np.ndarray, u_phys: np.ndarray, duration: float, p: PolyParams
) -> np.ndarray:
    """Integrate n scaled states (n, 5) over ``duration`` seconds with per-episode step control.

    The compiled kernel (:mod:`hoflon_cli.plants.poly_kernel`): the same states as
    :func:`_integrate_extrapolation_numpy`, bit for bit, in a fraction of the time.
    """
    order = int(p.order)
    if order < 2:
        raise PlantError(f"poly extrapolation order must be at least 2 (got {order})")
    xs = np.ascontiguousarray(xs, dtype=np.float64)
    u_phys = np.asarray(u_phys, dtype=np.float64)
    derived = _episode_constants(p)
    constants = np.array(
        [derived[name] if name in derived else getattr(p, name) for name in poly_kernel.CONSTANTS],
        dtype=np.float64,
    )
    out = np.empty_like(xs)
    status = poly_kernel.integrate_rows(
        xs,
        np.ascontiguousarray(u_phys[:, 0]),
        np.ascontiguousarray(u_phys[:, 1]),
        constants,
        np.asarray(p.atol, dtype=np.float64),
        float(p.rtol),
        order,
        float(p.first_step),
        float(duration),
        out,
    )
    if status == poly_kernel.UNDERFLOW:
        raise PlantError("poly extrapolation integrator failed: step size underflow")
    if status != poly_kernel.OK:  # pragma: no cover - defensive
        raise PlantError("poly extrapolation integrator did not finish an interval")
    return out


def _integrate_extrapolation_numpy(
    xs: np.ndarray, u_phys: np.ndarray, duration: float, p: PolyParams
) -> np.ndarray:
    """The integrator in NumPy, vectorised over episodes: the reference of the compiled one
    (tests, ``benchmarks/bench_plant_step.py``)."""
    n = xs.shape[0]
    x_all = [np.array(xs[:, c], dtype=float, copy=True) for c in range(5)]  # never a view
    t = np.zeros(n)
    h = np.full(n, float(p.first_step))
    done = np.zeros(n, dtype=bool)
    atol = p.atol
    order = int(p.order)
    if order < 2:
        raise PlantError(f"poly extrapolation order must be at least 2 (got {order})")
    with np.errstate(all="ignore"):
        for _ in range(100_000):
            idx = np.flatnonzero(~done)
            if idx.size == 0:
                break
            sel = idx if idx.size < n else slice(None)
            x = [c[sel] for c in x_all]
            system = _System(u_phys[sel], p)
            remaining = duration - t[sel]
            last = h[sel] >= remaining
            step = np.where(last, remaining, h[sel])
            x_new, err = _extrapolation_step(system, x, step, order)
            acc = np.zeros(len(step))
            for c in range(5):
                sc = atol[c] + p.rtol * np.maximum(np.abs(x[c]), np.abs(x_new[c]))
                ratio = err[c] / sc
                acc = acc + ratio * ratio
            err_norm = np.sqrt(acc / 5.0)
            ok = err_norm <= 1.0
            fac = 0.9 * np.power(np.maximum(err_norm, 1e-10), -1.0 / order)
            fac = np.where(np.isfinite(fac), np.clip(fac, 0.2, 4.0), 0.2)
            fac = np.where(ok, fac, np.minimum(fac, 0.7))
            for c in range(5):
                x_all[c][sel] = np.where(ok, x_new[c], x[c])
            t[sel] = np.where(ok, np.where(last, duration, t[sel] + step), t[sel])
            done[sel] = ok & last
            h[sel] = step * fac
            if np.any(h[sel] < 1e-9 * duration):
                raise PlantError("poly extrapolation integrator failed: step size underflow")
        else:  # pragma: no cover - defensive
            raise PlantError("poly extrapolation integrator did not finish an interval")
    return np.stack(x_all, axis=1)


def _integrate_ivp(
    xs: np.ndarray, u_phys: np.ndarray, duration: float, p: PolyParams, method: str
) -> np.ndarray:
    """Reference: one ``solve_ivp`` call per episode on the scaled state."""
    from scipy.integrate import solve_ivp

    out = np.empty_like(xs)
    for r in range(xs.shape[0]):
        u = u_phys[r]
        sol = solve_ivp(
            lambda t, y, u=u: scaled_rhs(t, y, u, p),
            (0.0, duration),
            xs[r],
            method=method,
            rtol=p.ivp_rtol,
            atol=p.ivp_atol,
        )
        if not sol.success:
            raise PlantError(f"poly {method} integrator failed: {sol.message}")
        out[r] = sol.y[:, -1]
    return out


def integrate_interval(
    xs: np.ndarray, actions: np.ndarray, params: PolyParams, duration: float = 1800.0
) -> np.ndarray:
    """Scaled states (n, 5) after ``duration`` s with scaled actions (n, 2) held constant."""
    u_phys = actions_to_physical(actions, params)
    method = params.integrator.lower()
    if method == "extrapolation":
        return _integrate_extrapolation(xs, u_phys, duration, params)
    if method == "extrapolation-numpy":
        return _integrate_extrapolation_numpy(xs, u_phys, duration, params)
    if method in ("bdf", "radau"):
        return _integrate_ivp(xs, u_phys, duration, params, "BDF" if method == "bdf" else "Radau")
    raise PlantError(
        f"unknown poly integrator '{params.integrator}' (known: {', '.join(INTEGRATORS)})"
    )


class PolyCSTR(Plant):
    """The polymerization CSTR start-up (see the module docstring)."""

    spec = POLY_SPEC
    parameter_groups = tuple(
        ParameterGroup(name, text)
        for name, text in (
            ("a_d", "initiator decomposition pre-exponential factor"),
            ("a_p", "propagation pre-exponential factor"),
            ("a_t", "termination pre-exponential factor"),
            ("heat_of_reaction", "heat of polymerization"),
            ("ua", "jacket heat-transfer coefficient (fouling)"),
            ("feed_temperature", "feed temperature"),
        )
    )
    group_fields = {g.name: (g.name,) for g in parameter_groups}
    sensor_spans = (6.0, 0.15, 5e-8, 1.5, 100.0 / 350.0)
    """Instrument ranges: M 0–600, I 0–15 kg/m3, R 0–5e-6 mol/m3, P 0–150 kg/m3, T 300–400 K.

    Each is of its signal's own size (the logs reach I 11.8 kg/m3, R 2.5e-6 mol/m3), so that a
    sensor bias of a few percent of span (``hoflon stress``) is a plausible instrument error.
    The earlier R range of 0–0.01 mol/m3 made a 2 % bias 80 times the largest radical
    concentration in the logs."""
    safety = SafetyLimits(ceilings={"T": 360.0})
    """The reactor temperature ceiling, just above the logs' highest 359.75 K."""

    def __init__(self, params: PolyParams | None = None, *, n_steps: int | None = None) -> None:
        params = params or PolyParams()
        if params.integrator.lower() not in INTEGRATORS:
            raise PlantError(
                f"unknown poly integrator '{params.integrator}' (known: {', '.join(INTEGRATORS)})"
            )
        super().__init__(params, n_steps=n_steps)
        self._x0 = initial_state(params)
        self._noise_std = np.asarray(params.noise_std, dtype=float)

    @classmethod
    def from_dict(cls, values: dict | None = None, *, n_steps: int | None = None) -> PolyCSTR:
        """Build from a dict of :class:`PolyParams` fields (PlantError on unknown keys)."""
        return cls(params_from_dict(PolyParams, "poly", values), n_steps=n_steps)

    def initial_state(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """The deterministic start state for every episode (draws nothing)."""
        return np.tile(self._x0, (len(rngs), 1))

    def measure(self, x: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """``y = x + sigma * rng.standard_normal(5)`` per episode (zero sigmas still draw)."""
        sigma = self._noise_std
        noise = np.stack([sigma * rng.standard_normal(5) for rng in rngs])
        return x + noise

    def transition(self, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Integrate one 1800 s interval with the configured integrator."""
        return integrate_interval(x, actions, self.params, self.spec.dt_seconds)

    @property
    def reward_function(self) -> ProgressProximityReward:
        """docs/method.md §2.4: alpha 50, sigma 0.05, beta_p 5000, e_{-1} = 1, no move term."""
        p = self.params
        return ProgressProximityReward(
            alpha=p.alpha,
            sigma=p.sigma,
            beta=p.beta_p,
            move_weights=(p.lambda_i, p.lambda_tc),
            initial_metric=p.initial_error,
        )


class CSTRCollocation:
    """The CSTR as the true-model oracle's collocation planner sees it (control/oracle.py).

    The NLP works on normalised states ``z = (x_phys − nlp_shift) / nlp_scale`` (M/100,
    I/10 kg/m3, R/1e-6 mol/m3, P/100, (T − 350)/10 K) so that IPOPT sees numbers of order one.
    The equations are :func:`derivatives`, the simulator's own.
    """

    nlp_scale = np.array([100.0, 10.0, 1e-6, 100.0, 10.0])
    """Physical units per NLP unit of [M, I, R, P, T]."""
    nlp_shift = np.array([0.0, 0.0, 0.0, 0.0, 350.0])
    """Physical value at NLP zero."""
    nlp_low = np.array([-np.inf, -np.inf, -np.inf, -np.inf, -10.0])
    """Bounds of the collocation states: interior points of a stiff transient may dip below
    zero, so only the temperature is kept in a sane range."""
    nlp_high = np.array([np.inf, np.inf, np.inf, np.inf, 15.0])
    """Upper bounds of the collocation states."""

    bound_margin = 0.1
    """K kept inside a temperature ceiling at the collocation points (the simulated trajectory
    between them may overshoot them slightly)."""

    def __init__(self, params: PolyParams) -> None:
        self.params = params

    def bounded(self, limits: SafetyLimits) -> CSTRCollocation:
        """The model with the plant's temperature ceiling/floor as bounds of the NLP's T."""
        out = CSTRCollocation(self.params)
        out.nlp_low, out.nlp_high = self.nlp_low.copy(), self.nlp_high.copy()
        shift, scale = self.nlp_shift[4], self.nlp_scale[4]
        if "T" in limits.ceilings:
            high = (limits.ceilings["T"] - self.bound_margin - shift) / scale
            out.nlp_high[4] = min(out.nlp_high[4], high)
        if "T" in limits.floors:
            low = (limits.floors["T"] + self.bound_margin - shift) / scale
            out.nlp_low[4] = max(out.nlp_low[4], low)
        return out

    def to_nlp(self, xs: np.ndarray) -> np.ndarray:
        """Scaled simulator states (..., 5) -> NLP states."""
        return (np.asarray(xs) * STATE_SCALE - self.nlp_shift) / self.nlp_scale

    def physical_rhs(self, x_phys: Any, u: Any, exp: Callable[[Any], Any]) -> list:
        """dx/dt of the physical state for scaled inputs ``u`` (any algebra, see derivatives)."""
        p = self.params
        inputs = [p.f_i_max * u[0], p.t_c_min + (p.t_c_max - p.t_c_min) * u[1]]
        return derivatives(x_phys, inputs, p, exp=exp)

    def tracked(self, z: Any) -> list:
        """The noise-free scaled tracked outputs [P, T] of NLP state ``z``."""
        p_s = z[3] * (self.nlp_scale[3] / 100.0)
        t_s = (z[4] * self.nlp_scale[4] + self.nlp_shift[4]) / 350.0
        return [p_s, t_s]


POLY_PI = PIBehaviour(
    law="conditional-integration",
    gain_names=("Kp_P", "Ki_P", "Kp_T", "Ki_T"),
    kp=(2.08, 0.024),
    ki=(1.6e-4, 7.6e-5),
    kp_bands=((0.3, 1.0), (0.3, 1.0)),
    ki_bands=((0.3, 1.0), (0.3, 1.0)),
    draw_order="interleaved",
    bias=(0.0, 0.535),
)
"""The CSTR's two PI loops (docs/method.md §2.3): base gains of the authors' code (the paper
prints half of them), each multiplied per run by U(0.3, 1.0); bias 0.535 on u_Tc."""


def _collocation_model(plant: Plant) -> CSTRCollocation:
    return CSTRCollocation(plant.params)


def _config_tables() -> dict[str, Any]:
    from hoflon_cli.config import package_defaults

    return package_defaults("poly")


POLY = PlantDefinition(
    spec=POLY_SPEC,
    loops=LoopRule(loop_map=(0, 1), increment=1800.0, divisor=1000.0, hold="on-bound"),
    reward=PolyCSTR().reward_function,
    simulator=PolyCSTR.from_dict,
    behaviour=POLY_PI,
    config_tables=_config_tables,
    oracle_model=_collocation_model,
    reference=ReferenceTable(
        rows={
            "historical": {"rmse_err_P": (0.222, 0.026), "rmse_err_T": (0.006, 0.001),
                           "cumulative_reward": (10135.0, 1561.0)},
            "iql": {"rmse_err_P": (0.242, 0.003), "rmse_err_T": (0.004, 0.000),
                    "cumulative_reward": (10583.0, 86.0)},
            "hoflon": {"rmse_err_P": (0.187, 0.003), "rmse_err_T": (0.003, 0.000),
                       "cumulative_reward": (13044.0, 139.0)},
        },
    ),
    failure=FailureRule(below=6000.0, source="the authors' threshold"),
    authors_layout=AuthorsLayout(
        name="authors-poly",
        columns=("run_id", "time_min", "A", "I", "R", "P", "T", "err_P", "err_T",
                 "int_err_P", "int_err_T", "u_I", "u_Tc", "reward"),
        renames={"A": "M"},
        reference="docs/method.md §2.5",
    ),
    aliases=("poly",),
)  # fmt: skip
"""The polymerization CSTR start-up."""

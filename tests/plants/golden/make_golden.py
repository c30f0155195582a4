"""Regenerate ``golden_values.json``: reference trajectories of both plants, made WITHOUT hoflon.

Run from the repository root::

    .venv/bin/python tests/plants/golden/make_golden.py

The physics here is written out independently of ``hoflon_cli.plants`` (the only thing read
from hoflon is each plant's ``spec.version``, which is stored with its values):

* Polymerization CSTR: the ODE right-hand side below, on the PHYSICAL state
  [M, I, R, P, T] (kg/m3, kg/m3, mol/m3, kg/m3, K), integrated over each 1800 s step (actions
  held) by ``scipy.integrate.solve_ivp(method="Radau", rtol=1e-11)`` with per-component
  absolute tolerances far below each state's size (``CSTR_ATOL``).
* Paper machine: the Ko et al. (2003) LTI model with the matrices copied from the paper's
  LaTeX (A[4, 4] = 0.6193, the authors' code, where the paper prints 0.619); every dot
  product is an exactly rounded ``math.fsum``, so the numbers do not depend on the BLAS.

Both reproduce the simulators' random draws (one ``numpy.random.default_rng(seed)`` per
episode) so that the rewards, which are paid on noisy measurements, can be compared too:

* CSTR: y_0 = x_0 + sigma * rng.standard_normal(5) after reset, then y_{k+1} likewise after
  each step's integration (all five draws are consumed even where sigma is 0).
* Paper: x_0 = rng.uniform(-0.1, 0.1, 10) first, then each measurement draws
  n = rng.uniform(0.97, 1.03, 3).

Each episode stores its seed, its open-loop action schedule as blocks ``[[n_steps, action],
...]`` (scaled actions), the true states x_0..x_N (CSTR: scaled; paper: the model's deviation
state), the scaled measurements y_0..y_N and the rewards r_0..r_{N-1}. The output has sorted
keys and ``repr`` floats, one row per line, so it is byte-for-byte deterministic. CSTR values
are rounded to 13 significant digits: rerunning with rtol 1e-13 and 100x tighter atol moves
them by at most ~3e-12 relative (the radicals R; the others ~1e-14), so later digits are
integration noise that could vary with the scipy version. Paper-machine values are stored in
full (they agree with hoflon to ~1e-13 absolute, too close for any rounding).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

HERE = Path(__file__).resolve().parent
OUTPUT = HERE / "golden_values.json"
sys.path.insert(0, str(HERE.parents[2]))  # the repository root, for hoflon_cli's version numbers

FORMAT = 1


def expand(blocks: list[list]) -> list[list[float]]:
    """Per-step actions of a block schedule [[n_steps, action], ...]."""
    return [list(map(float, a)) for n, a in blocks for _ in range(n)]


# =============================================================================================
# Polymerization CSTR
# =============================================================================================
R_GAS = 8.314  # J/mol/K
RHO = 1000.0  # kg/m3
CP = 2000.0  # J/kg/K
UA = 550.0  # W/K
VOLUME = 1.0  # m3
W_M = 100.0  # kg/h monomer feed
W_S = 80.0  # kg/h solvent feed
T_FEED = 350.0  # K
MW_M = 0.100  # kg/mol
MW_I = 0.165  # kg/mol
A_D, E_D = 1e9, 125_000.0  # 1/s, J/mol
A_P, E_P = 4e4, 25_000.0  # m3/mol/s, J/mol
A_T, E_T = 1e6, 15_000.0  # m3/mol/s, J/mol
DELTA_H = 100_000.0  # J/mol

CSTR_DT = 1800.0  # s per step
CSTR_SCALE = (100.0, 100.0, 100.0, 100.0, 350.0)  # physical units per scaled unit
CSTR_SIGMA = (0.02, 0.0, 0.0, 0.005, 0.0005714)  # measurement noise on the scaled state
CSTR_RTOL = 1e-11
# Physical sizes: M ~ 5e2, I ~ 1e1, R ~ 1e-6, P ~ 1e2, T ~ 3.5e2.
CSTR_ATOL = (1e-9, 1e-11, 1e-18, 1e-9, 1e-9)
CSTR_STEPS = 30
CSTR_DIGITS = 13


def cstr_rhs(_t: float, x: np.ndarray, f_i: float, t_c: float) -> np.ndarray:
    """d/dt of the physical state [M, I, R, P, T] with f_I [kg/h] and T_c [K] held."""
    m, i, r, p, temp = x
    k_d = A_D * math.exp(-E_D / (R_GAS * temp))
    k_p = A_P * math.exp(-E_P / (R_GAS * temp))
    k_t = A_T * math.exp(-E_T / (R_GAS * temp))
    flow = (f_i + W_M + W_S) / (RHO * 3600.0)  # m3/s
    dil = flow / VOLUME  # 1/s
    r_d = k_d * i / MW_I  # mol/m3/s
    r_p = k_p * r * m / MW_M  # mol/m3/s
    r_t = k_t * r * r  # mol/m3/s
    return np.array(
        [
            W_M / (3600.0 * VOLUME) - dil * m - r_p * MW_M,
            f_i / (3600.0 * VOLUME) - dil * i - r_d * MW_I,
            2.0 * r_d - 2.0 * r_t,
            r_p * MW_M - dil * p,
            (DELTA_H * r_p * VOLUME - UA * (temp - t_c) + RHO * CP * flow * (T_FEED - temp))
            / (RHO * CP * VOLUME),
        ]
    )


def cstr_step(x: np.ndarray, action: list[float]) -> np.ndarray:
    """Physical state after one 1800 s step with the scaled action held."""
    f_i = 2.5 * action[0]
    t_c = 280.0 + 120.0 * action[1]
    sol = solve_ivp(
        cstr_rhs,
        (0.0, CSTR_DT),
        x,
        method="Radau",
        rtol=CSTR_RTOL,
        atol=np.array(CSTR_ATOL),
        args=(f_i, t_c),
    )
    if not sol.success:
        raise RuntimeError(f"Radau failed: {sol.message}")
    return sol.y[:, -1]


def cstr_episode(seed: int, schedule: list[list]) -> dict:
    """True scaled states x_0..x_N, measurements y_0..y_N and rewards r_0..r_{N-1}."""
    actions = expand(schedule)
    rng = np.random.default_rng(seed)
    scale = np.array(CSTR_SCALE)
    sigma = np.array(CSTR_SIGMA)
    x = np.array([W_M * RHO / (W_M + W_S), 0.0, 0.0, 0.0, 350.0])  # M0 = 555.56 kg/m3

    def measure(x_phys: np.ndarray) -> np.ndarray:
        return x_phys / scale + sigma * rng.standard_normal(5)

    states, observations, rewards = [x / scale], [measure(x)], []
    e_prev = 1.0  # e_{-1}
    for a in actions:
        y = observations[-1]
        e = (y[3] - 1.0) ** 2 + (y[4] - 1.0) ** 2
        rewards.append(50.0 * (-e + math.exp(-e / 0.05**2)) + 5000.0 * (e_prev - e))
        e_prev = e
        x = cstr_step(x, a)
        states.append(x / scale)
        observations.append(measure(x))
    return {
        "seed": seed,
        "action_blocks": schedule,
        "states": [_round_row(s, CSTR_DIGITS) for s in states],
        "observations": [_round_row(o, CSTR_DIGITS) for o in observations],
        "rewards": _round_row(rewards, CSTR_DIGITS),
    }


def cstr_schedules() -> dict[str, list[list]]:
    """Open-loop scaled action schedules [u_I, u_Tc] as blocks [[n_steps, action], ...]."""
    corners = [[1.0, 0.5], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [0.5, 0.5]]
    return {
        # slow start-up that ends near the set-point P = T = 1 (exercises the proximity bump)
        "constant_startup": [[CSTR_STEPS, [1.0, 0.5]]],
        # warmer coolant: ignition, overshoot to P ~ 4 and a relaxation oscillation
        "constant_ignition": [[CSTR_STEPS, [0.6, 0.6]]],
        # 5-step blocks through the corners of the action box: thermal runaway to ~480 K
        "piecewise_bounds": [[5, a] for a in corners],
    }


# =============================================================================================
# Paper machine (Ko et al. 2003), matrices as printed in the paper except A[4, 4]
# =============================================================================================
PAPER_A = (
    (0.676, 0.349, -0.153, -2.462, -2.182, 0.735, -0.477, -1.326, 0.201, -0.199),
    (-1.309, 2.494, -0.601, -10.70, -3.071, -0.850, -0.803, -3.458, 0.641, -0.372),
    (0.941, -1.215, 1.472, 9.160, 4.575, -3.024, 1.526, 4.882, -1.176, 0.902),
    (-0.305, 0.362, -0.132, -1.566, -0.493, -0.145, -0.079, -0.553, 0.151, -0.025),
    (-0.043, 0.077, -0.029, -0.612, 0.6193, 0.449, 0.164, -0.017, -0.098, 0.035),
    (-0.318, 0.358, -0.108, -2.318, 0.066, 0.193, -0.523, -0.131, 0.146, 0.064),
    (-0.027, 0.071, -0.021, -0.491, 0.052, 0.398, 0.542, -0.111, 0.434, -0.060),
    (0.179, -0.203, 0.024, 1.140, -0.029, -0.006, -0.046, -0.143, 0.162, 0.023),
    (0.437, -0.511, 0.161, 3.481, 0.593, 0.311, -0.526, -0.215, 0.584, 0.220),
    (0.420, -0.519, 0.174, 3.604, 0.577, 0.241, 0.102, 0.272, -0.462, 0.354),
)
PAPER_B = (
    (-5.15e-3, -1.977e-2, 7.755e-1, -1.381e-2),
    (-1.938e-2, -5.644e-2, 3.630, -5.918e-2),
    (-1.642e-2, 3.865e-2, -5.436e-1, 5.292e-2),
    (-2.95e-3, -7.79e-3, 4.429e-1, -1.406e-2),
    (7.13e-3, -8.50e-4, -6.990e-1, -4.00e-3),
    (-1.25e-2, 3.40e-4, 8.226e-1, -1.156e-2),
    (5.65e-3, 1.84e-3, -2.227e-1, -3.76e-3),
    (7.23e-3, -1.536e-2, 9.547e-1, 4.46e-3),
    (6.13e-3, 8.90e-4, 2.952e-1, 1.798e-2),
    (1.09e-3, 4.58e-3, 4.471e-2, 1.986e-2),
)
PAPER_C = (
    (-1.742, 0.390, 0.118, 2.347, -2.043, 1.614, -0.316, 0.125, 0.037, -0.141),
    (-0.304, -0.088, -0.159, -0.141, -0.419, -0.070, 0.064, -0.355, -0.106, 0.132),
    (-0.207, 0.189, 0.002, -2.854, -0.934, 0.275, -0.256, -0.822, 0.159, -0.186),
)
Y_NOM = (64.0, 7.0, 9.0)
U_MIN = (300.0, 0.0, 1.0, 800.0)
U_MAX = (600.0, 200.0, 3.0, 1000.0)
U_NOM = (450.0, 100.0, 2.0, 950.0)
PAPER_SETPOINT = ((102.0 - 64.0) / 64.0, (17.0 - 7.0) / 7.0, 0.0)  # grade D, scaled
PAPER_STEPS = 60


def _dot(row: tuple[float, ...], v: list[float]) -> float:
    return math.fsum(a * b for a, b in zip(row, v, strict=True))


def paper_episode(seed: int, schedule: list[list]) -> dict:
    """True states x_0..x_N, scaled measurements y_0..y_N and rewards r_0..r_{N-1}."""
    actions = expand(schedule)
    rng = np.random.default_rng(seed)
    x = [float(v) for v in rng.uniform(-0.1, 0.1, 10)]  # drawn first

    def measure(x: list[float]) -> list[float]:
        noise = rng.uniform(0.97, 1.03, 3)
        out = []
        for i in range(3):
            y_phys = (Y_NOM[i] + _dot(PAPER_C[i], x)) * float(noise[i])
            out.append((y_phys - Y_NOM[i]) / Y_NOM[i])
        return out

    states, observations, rewards = [x], [measure(x)], []
    m_prev = None
    for a in actions:
        y = observations[-1]
        m = math.fsum((PAPER_SETPOINT[i] - y[i]) ** 2 for i in range(3))
        r = 10.0 * (-m + math.exp(-m / 0.2**2))
        if m_prev is not None:
            r += m_prev - m
        rewards.append(r)
        m_prev = m
        du = [U_MIN[j] + (U_MAX[j] - U_MIN[j]) * (a[j] + 1.0) / 2.0 - U_NOM[j] for j in range(4)]
        x = [math.fsum((_dot(PAPER_A[i], x), _dot(PAPER_B[i], du))) for i in range(10)]
        states.append(x)
        observations.append(measure(x))
    return {
        "seed": seed,
        "action_blocks": schedule,
        "states": states,
        "observations": observations,
        "rewards": rewards,
    }


def paper_schedules() -> dict[str, list[list]]:
    """Open-loop scaled action schedules [U1, U2, U3, U4] as blocks [[n_steps, action], ...]."""
    blocks = [
        [1.0, 1.0, 1.0, 1.0],
        [-1.0, -1.0, -1.0, -1.0],
        [1.0, -1.0, 1.0, -1.0],
        [-1.0, 1.0, -1.0, 1.0],
        [0.0, 0.0, 0.0, 0.5],  # the nominal (grade A) inputs
        [1.0, 1.0, -1.0, -1.0],
    ]
    return {
        "constant_offset": [[PAPER_STEPS, [0.6, 0.8, -0.1, 0.2]]],
        # 10-step blocks: all high, all low, alternating, nominal, mixed
        "piecewise_bounds": [[10, a] for a in blocks],
    }


def paper_checks() -> dict:
    """Spectral radius of A and the steady-state gain C (I - A)^-1 B."""
    a, b, c = np.array(PAPER_A), np.array(PAPER_B), np.array(PAPER_C)
    gain = c @ np.linalg.solve(np.eye(10) - a, b)
    return {
        "spectral_radius": _round(float(np.max(np.abs(np.linalg.eigvals(a)))), 12),
        "steady_state_gain": [_round_row(row, 12) for row in gain],
    }


# =============================================================================================
# Output
# =============================================================================================
def _round(v: float, digits: int) -> float:
    return float(f"{v:.{digits}g}")


def _round_row(row, digits: int) -> list[float]:
    return [_round(float(v), digits) for v in row]


def _dump(obj, indent: int = 0) -> str:
    """JSON with sorted keys; dicts and long lists indented, short or flat lists on one line."""
    pad = " " * indent
    if isinstance(obj, dict):
        items = [
            f"{pad} {json.dumps(k)}: {_dump(obj[k], indent + 1)}" for k in sorted(obj, key=str)
        ]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}" if items else "{}"
    if isinstance(obj, list):
        flat = all(not isinstance(v, (list, dict)) for v in obj)
        inline = "[" + ", ".join(_dump(v, indent + 1) for v in obj) + "]"
        if flat or (len(inline) <= 100 and "{" not in inline):
            return inline
        return "[\n" + ",\n".join(f"{pad} {_dump(v, indent + 1)}" for v in obj) + "\n" + pad + "]"
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ValueError("non-finite value in golden data")
        return repr(obj)
    return json.dumps(obj)


def build() -> dict:
    from hoflon_cli.plants.paper import PAPER_SPEC  # version numbers only
    from hoflon_cli.plants.poly import POLY_SPEC

    cstr_seeds = {"constant_startup": 101, "constant_ignition": 102, "piecewise_bounds": 103}
    paper_seeds = {"constant_offset": 201, "piecewise_bounds": 202}
    return {
        "format": FORMAT,
        "generator": "tests/plants/golden/make_golden.py",
        "plants": {
            "polymerization-cstr": {
                "version": POLY_SPEC.version,
                "dt_seconds": CSTR_DT,
                "reference": (
                    f"solve_ivp Radau on the physical state, rtol {CSTR_RTOL:g}, "
                    f"atol {list(CSTR_ATOL)}; values rounded to {CSTR_DIGITS} significant digits"
                ),
                "episodes": {
                    name: cstr_episode(cstr_seeds[name], acts)
                    for name, acts in cstr_schedules().items()
                },
            },
            "paper-machine": {
                "version": PAPER_SPEC.version,
                "reference": "LTI recursion with math.fsum dot products, full precision",
                "checks": paper_checks(),
                "episodes": {
                    name: paper_episode(paper_seeds[name], acts)
                    for name, acts in paper_schedules().items()
                },
            },
        },
    }


def main() -> None:
    text = _dump(build()) + "\n"
    json.loads(text)  # well-formed
    OUTPUT.write_text(text, encoding="utf-8")
    print(f"wrote {OUTPUT} ({len(text.encode())} bytes)")


if __name__ == "__main__":
    main()

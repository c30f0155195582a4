"""The CSTR's extrapolation integrator compiled by numba, one episode at a time.

It is the integrator of :func:`hoflon_cli.plants.poly._integrate_extrapolation_numpy` (linearly
implicit Euler with Aitken-Neville extrapolation, the Jacobian at the start of each step,
per-episode step control) written for one episode's scalars instead of NumPy arrays over the
episodes. Every operation is the same IEEE operation in the same order (no fast-math, no fused
multiply-add, ``exp`` and ``pow`` from the C library as NumPy's own float64 loops use here), so
its states equal the NumPy loop's bit for bit (``tests/plants/test_poly_kernel.py``). NumPy's
loop pays its Python overhead for every sub-step whatever the batch size: for the oracle's
handful of candidate plans that is ≈ 32 ms an interval, where this kernel takes well under one.

The episode-independent constants are computed once in Python by the same function ``_System``
uses (``poly._episode_constants``) and handed over in one array (:data:`CONSTANTS`).
"""

from __future__ import annotations

import math

import numpy as np

from hoflon_cli.jit import compiled

__all__ = ["CONSTANTS", "integrate_rows"]

CONSTANTS = (
    "a_d",
    "e_d",
    "a_p",
    "e_p",
    "a_t",
    "e_t",
    "gas_constant",
    "mw_initiator",
    "feed_temperature",
    "feed_m",
    "monomer_feed",
    "solvent_feed",
    "flow_denominator",
    "volume",
    "initiator_denominator",
    "ua_term",
    "heat",
)
"""The order of the kernel's constant array (``flow_denominator`` = ρ·3600,
``initiator_denominator`` = 3600·V, the rest as in ``_System``)."""

OK, UNDERFLOW, UNFINISHED = 0, 1, 2
"""Status codes of :func:`integrate_rows`."""


@compiled(error_model="numpy")
def integrate_rows(
    xs, f_i, t_c, k, atol, rtol, order, first_step, duration, out
):  # pragma: no cover - compiled
    """Integrate each row of ``xs`` (n, 5) over ``duration`` s into ``out``; returns a status."""
    a_d, e_d, a_p, e_p, a_t, e_t = k[0], k[1], k[2], k[3], k[4], k[5]
    gas, mw_i, t_feed, feed_m = k[6], k[7], k[8], k[9]
    w_m, w_s, flow_den, volume, init_den, ua_term, heat = (
        k[10],
        k[11],
        k[12],
        k[13],
        k[14],
        k[15],
        k[16],
    )
    exponent = -1.0 / order
    floor = 1e-9 * duration
    x = np.empty(5)
    y = np.empty(5)
    b = np.empty(5)
    table = np.empty((order, order, 5))
    for row in range(xs.shape[0]):
        dil = (f_i[row] + w_m + w_s) / flow_den / volume
        feed_i = f_i[row] / init_den / 100.0
        tc = t_c[row]
        for c in range(5):
            x[c] = xs[row, c]
        t = 0.0
        h = first_step
        finished = False
        for _ in range(100_000):
            remaining = duration - t
            last = h >= remaining
            step = remaining if last else h
            # the Jacobian at x (``_System.jac``)
            m, i, r, temp = x[0] * 100.0, x[1] * 100.0, x[2] * 100.0, x[4] * 350.0
            inv_rt = 1.0 / (gas * temp)
            k_d = a_d * math.exp(-e_d * inv_rt)
            k_p = a_p * math.exp(-e_p * inv_rt)
            k_t = a_t * math.exp(-e_t * inv_rt)
            inv_rt2 = 1.0 / (gas * temp * temp)
            dk_d, dk_p, dk_t = k_d * e_d * inv_rt2, k_p * e_p * inv_rt2, k_t * e_t * inv_rt2
            to_c = 350.0 / 100.0
            j_mm = -dil - k_p * r
            j_mr = -k_p * m
            j_mt = -dk_p * r * m * to_c
            j_ii = -dil - k_d
            j_it = -dk_d * i * to_c
            j_ri = 2.0 * k_d / mw_i
            j_rr = -4.0 * k_t * r
            j_rt = (2.0 * dk_d * i / mw_i - 2.0 * dk_t * r * r) * to_c
            j_pm = k_p * r
            j_pr = k_p * m
            j_pp = -dil
            j_pt = dk_p * r * m * to_c
            j_tm = heat * k_p * r / to_c
            j_tr = heat * k_p * m / to_c
            j_tt = heat * dk_p * r * m - ua_term - dil
            for jj in range(1, order + 1):
                sub = step / jj
                # ``_Factor``: (I − sub·J) eliminated in the order I, M, R, T, P
                a_mm = 1.0 + -sub * j_mm
                a_mr = -sub * j_mr
                a_mt = -sub * j_mt
                a_ii = 1.0 + -sub * j_ii
                a_it = -sub * j_it
                a_ri = -sub * j_ri
                a_rr = 1.0 + -sub * j_rr
                a_rt = -sub * j_rt
                a_pm = -sub * j_pm
                a_pr = -sub * j_pr
                a_pp = 1.0 + -sub * j_pp
                a_pt = -sub * j_pt
                a_tm = -sub * j_tm
                a_tr = -sub * j_tr
                a_tt = 1.0 + -sub * j_tt
                ri = a_ri / a_ii
                rt = a_rt - ri * a_it
                tm = a_tm / a_mm
                tr = a_tr - tm * a_mr
                tt = a_tt - tm * a_mt
                tr_rr = tr / a_rr
                tt = tt - tr_rr * rt
                for c in range(5):
                    y[c] = x[c]
                for _sub_step in range(jj):
                    # ``_System.f`` at y, times sub
                    ym, yi, yr, yp, yt = (
                        y[0] * 100.0,
                        y[1] * 100.0,
                        y[2] * 100.0,
                        y[3] * 100.0,
                        y[4] * 350.0,
                    )
                    inv = 1.0 / (gas * yt)
                    kd = a_d * math.exp(-e_d * inv)
                    kp = a_p * math.exp(-e_p * inv)
                    kt = a_t * math.exp(-e_t * inv)
                    prop = kp * yr * ym
                    decomp = kd * yi
                    b[0] = sub * (feed_m - (dil * ym + prop) / 100.0)
                    b[1] = sub * (feed_i - (dil * yi + decomp) / 100.0)
                    b[2] = sub * ((2.0 * decomp / mw_i - 2.0 * kt * yr * yr) / 100.0)
                    b[3] = sub * ((prop - dil * yp) / 100.0)
                    b[4] = sub * ((heat * prop - ua_term * (yt - tc) + dil * (t_feed - yt)) / 350.0)
                    # ``_Factor.solve``
                    b_m, b_i, b_r, b_p, b_t = b[0], b[1], b[2], b[3], b[4]
                    b_r = b_r - ri * b_i
                    b_t = b_t - tm * b_m
                    b_t = b_t - tr_rr * b_r
                    z_t = b_t / tt
                    z_r = (b_r - rt * z_t) / a_rr
                    z_m = (b_m - a_mr * z_r - a_mt * z_t) / a_mm
                    z_i = (b_i - a_it * z_t) / a_ii
                    z_p = (b_p - a_pm * z_m - a_pr * z_r - a_pt * z_t) / a_pp
                    y[0] = y[0] + z_m
                    y[1] = y[1] + z_i
                    y[2] = y[2] + z_r
                    y[3] = y[3] + z_p
                    y[4] = y[4] + z_t
                for c in range(5):
                    table[jj - 1, 0, c] = y[c]
                for kk in range(1, jj):
                    ratio = jj / (jj - kk) - 1.0
                    for c in range(5):
                        here = table[jj - 1, kk - 1, c]
                        table[jj - 1, kk, c] = here + (here - table[jj - 2, kk - 1, c]) / ratio
            acc = 0.0
            for c in range(5):
                new = table[order - 1, order - 1, c]
                err = new - table[order - 1, order - 2, c]
                ax, an = abs(x[c]), abs(new)
                bigger = ax if ax != ax else (an if an != an else max(ax, an))  # NaN wins
                ratio = err / (atol[c] + rtol * bigger)
                acc = acc + ratio * ratio
            err_norm = math.sqrt(acc / 5.0)
            ok = err_norm <= 1.0
            clamped = err_norm if err_norm != err_norm else max(err_norm, 1e-10)
            fac = 0.9 * clamped**exponent
            fac = min(max(fac, 0.2), 4.0) if math.isfinite(fac) else 0.2
            if not ok:
                fac = min(fac, 0.7)
            if ok:
                for c in range(5):
                    x[c] = table[order - 1, order - 1, c]
                t = duration if last else t + step
            h = step * fac
            if h < floor:
                return UNDERFLOW
            if ok and last:
                finished = True
                break
        if not finished:
            return UNFINISHED
        for c in range(5):
            out[row, c] = x[c]
    return OK

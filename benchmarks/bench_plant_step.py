"""Benchmark: one CSTR interval (1 800 s) by the compiled integrator against the NumPy loop.

Both integrate the same states with the same actions in the same run: batches of 1, 11 (the
oracle's candidate plans at a step), 50 (a lockstep chunk of episodes) and 100 rows, on states
along trajectories from the start-up under random actions (seeded). Reports the median time
per call of each, their ratio and whether every state is bit-identical. Prints one JSON object.
The compiled kernel's first call (compilation, or loading numba's disk cache) is timed apart.

Usage: .venv/bin/python benchmarks/bench_plant_step.py [--batches 1 11 50 100] [--calls 40]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from hoflon_cli.plants import poly as poly_mod

__all__ = ["main"]


def _states(n: int, steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(state, physical input) pairs along n random-action trajectories from the start."""
    p = poly_mod.PolyParams()
    rng = np.random.default_rng(seed)
    x = np.tile(poly_mod.initial_state(p), (n, 1))
    pairs = []
    for _ in range(steps):
        u = poly_mod.actions_to_physical(rng.uniform(0.0, 1.0, (n, 2)), p)
        pairs.append((x, u))
        x = poly_mod._integrate_extrapolation(x, u, 1800.0, p)
    return pairs


def _median_ms(
    function: Callable[..., np.ndarray],
    pairs: list[tuple[np.ndarray, np.ndarray]],
    p: poly_mod.PolyParams,
) -> tuple[float, list[np.ndarray]]:
    times, outs = [], []
    for x, u in pairs:
        start = time.perf_counter()
        outs.append(function(x, u, 1800.0, p))
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times)), outs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 11, 50, 100])
    parser.add_argument("--calls", type=int, default=40, help="intervals timed per batch size")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    p = poly_mod.PolyParams()
    x0 = poly_mod.initial_state(p)[None, :]
    u0 = poly_mod.actions_to_physical(np.array([[0.5, 0.5]]), p)
    start = time.perf_counter()
    poly_mod._integrate_extrapolation(x0, u0, 1800.0, p)
    out: dict = {"first_call_s": round(time.perf_counter() - start, 3), "batches": {}}
    for n in args.batches:
        pairs = _states(n, args.calls, args.seed)
        numpy_ms, reference = _median_ms(poly_mod._integrate_extrapolation_numpy, pairs, p)
        compiled_ms, compiled = _median_ms(poly_mod._integrate_extrapolation, pairs, p)
        out["batches"][str(n)] = {
            "numpy_ms": round(numpy_ms, 3),
            "compiled_ms": round(compiled_ms, 4),
            "speedup": round(numpy_ms / compiled_ms, 1),
            "bit_identical": all(
                np.array_equal(a.view(np.uint64), b.view(np.uint64))
                for a, b in zip(reference, compiled, strict=True)
            ),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

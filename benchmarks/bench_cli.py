"""How quickly the CLI answers: `hoflon --help` and `hoflon store list` on an empty store.

Baseline in the same run: a bare `python -c pass` (interpreter start-up). Prints JSON with the
median of N runs of each and the ratio to the baseline.

    .venv/bin/python benchmarks/bench_cli.py [--repeat 10]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time


def median_seconds(argv: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    cli = [sys.executable, "-m", "hoflon_cli.cli.main"]
    with tempfile.TemporaryDirectory() as store:
        baseline = median_seconds([sys.executable, "-c", "pass"], args.repeat)
        help_s = median_seconds([*cli, "--help"], args.repeat)
        list_s = median_seconds([*cli, "--store", store, "store", "list"], args.repeat)
    print(
        json.dumps(
            {
                "benchmark": "cli_startup",
                "repeat": args.repeat,
                "python_startup_s": round(baseline, 4),
                "help_s": round(help_s, 4),
                "store_list_empty_s": round(list_s, 4),
                "help_over_python_startup": round(help_s / baseline, 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()

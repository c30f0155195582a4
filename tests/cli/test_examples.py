"""The examples run as a user would run them."""

from __future__ import annotations

import runpy
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_bring_your_own_data_demo(tmp_path) -> None:
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / "bring_your_own_data.py")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "3 runs, 600 rows" in out.stdout


def test_bring_your_own_data_rejects_a_bad_csv(tmp_path) -> None:
    module = runpy.run_path(str(EXAMPLES / "bring_your_own_data.py"))
    bad = tmp_path / "bad.csv"
    bad.write_text("batch,sample,polymer_kg_m3\n0,0,1.0\n")
    assert module["main"]([str(bad), str(tmp_path / "out.parquet")]) == 2
    assert not (tmp_path / "out.parquet").exists()


def test_historian_example_runs_end_to_end(tmp_path) -> None:
    """import-data -> train -> shadow through the CLI, then the shadow's verdict on the simulator."""
    done = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "historian_shadow.py"),
            "--small",
            "--workdir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "predicted improvement is confirmed by the simulator" in done.stdout
    assert "predicted improvement: mean Q̂(a*) - Q̂(a) = +" in done.stdout  # a positive gain
    for run in (17, 18, 19):  # the last 3 of the 20 start-ups, each checked in closed loop
        assert f"run {run}: logged PI" in done.stdout and "NOT better" not in done.stdout
    assert "HOFLON's action equals the shadow's recommendation" in done.stdout
    assert (tmp_path / "store" / "r101-reactor" / "shadow").is_dir()

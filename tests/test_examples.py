"""The examples run as a user would run them."""

from __future__ import annotations

import runpy
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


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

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


def test_historian_example_runs_end_to_end(tmp_path, capsys, cli) -> None:
    """import-data -> train -> shadow through the CLI, then the shadow's verdict on the simulator.

    The example's own ``main`` runs in this process, its ``hoflon`` commands through the
    in-process CLI runner (the same app a console script runs, without an interpreter start-up
    per command; ``bring_your_own_data.py`` above covers running an example as a script).
    """
    module = runpy.run_path(str(EXAMPLES / "historian_shadow.py"))

    def hoflon(store, *args):
        print("$ hoflon " + " ".join(args))
        return cli.json_out(cli(store, *args, json=True))

    module["main"].__globals__["hoflon"] = hoflon
    code = module["main"](["--small", "--workdir", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "predicted improvement is confirmed by the simulator" in out
    assert "predicted improvement: mean Q̂(a*) - Q̂(a) = +" in out  # a positive gain
    for run in (17, 18, 19):  # the last 3 of the 20 start-ups, each checked in closed loop
        assert f"run {run}: logged PI" in out and "NOT better" not in out
    assert "HOFLON's action equals the shadow's recommendation" in out
    assert (tmp_path / "store" / "r101-reactor" / "shadow").is_dir()

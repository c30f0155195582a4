"""Use hoflon on a "real" plant: historian CSV in, shadow-mode verdict out.

A real plant has no simulator, only its historian. This example plays that part with the
polymerization CSTR: it exports PI-controlled start-ups as a historian would (physical units,
plant-style tag names, a units row, batch ids and time stamps), then runs the deployment path a
plant engineer would, through the ``hoflon`` command line:

1. ``hoflon import-data --plant-spec examples/historian_plant.toml --input historian.csv``
   checks the log against the plant description and stores it as a dataset;
2. ``hoflon train-critic`` / ``train-aae --plant r101-reactor`` train on it (the imported
   plant's name now works as ``--plant``);
3. ``hoflon shadow --plant r101-reactor --runs last:3`` replays the last logged start-ups and
   reports what HOFLON would have done at every step, and how far off the data it would go.

Because the "plant" is secretly the simulator, the example finally does what nobody can do on a
real plant: it runs HOFLON's recommendations in closed loop on the same noise as the logged
runs, and checks that the improvement shadow mode predicted is real — and that at k = 0, where
the closed loop stands exactly in the logged state, HOFLON's action is the shadow's
recommendation (shadow mode runs the controller's own decision function).

    python examples/historian_shadow.py            # 40 start-ups, under a minute
    python examples/historian_shadow.py --small    # 20 start-ups (what the test runs)
    python examples/historian_shadow.py --workdir out   # keep the CSV and the store in ./out
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.plants import POLY
from hoflon_cli.plants.description import load_description
from hoflon_cli.policies.pi import AfterBehaviourDraws

HERE = Path(__file__).resolve().parent
DESCRIPTION = HERE / "historian_plant.toml"
START = pd.Timestamp("2026-03-01T06:00:00Z")


def export_historian_csv(path: Path, n_runs: int, seed: int = 7) -> pd.DataFrame:
    """Simulate ``n_runs`` PI start-ups and write them as a historian CSV (physical units).

    Returns the simulator's own (scaled) dataset, for the closed-loop check at the end.
    """
    description = load_description(DESCRIPTION)
    frame = generate_dataset(POLY, n_runs, seed=seed).frame
    log = pd.DataFrame({"BATCH_ID": [f"R101-{2026_0000 + r}" for r in frame["run_id"]]})
    stamps = START + pd.to_timedelta(frame["run_id"] * 7, unit="D")
    stamps = stamps + pd.to_timedelta(frame["step"] * description.dt_seconds, unit="s")
    log["TIMESTAMP"] = stamps.dt.strftime("%Y-%m-%dT%H:%M:%SZ")
    for signal in description.signals:  # scaled -> physical with the description's scaling
        log[signal.tag] = signal.signal().to_physical(frame[signal.name].to_numpy())
    units = {"BATCH_ID": "", "TIMESTAMP": ""} | {s.tag: s.unit for s in description.signals}
    with path.open("w", newline="") as handle:
        handle.write(",".join(log.columns) + "\n")
        handle.write(",".join(units[c] for c in log.columns) + "\n")  # the units row
        log.to_csv(handle, index=False, header=False)
    return frame


def hoflon(store: Path, *args: str) -> dict:
    """Run one ``hoflon`` command as a user would; returns its --json output."""
    command = [sys.executable, "-c", "from hoflon_cli.cli.main import main; main()"]
    print("$ hoflon " + " ".join(args), flush=True)
    done = subprocess.run(
        [*command, "--store", str(store), "--json", *args], capture_output=True, text=True
    )
    if done.returncode != 0:
        sys.stderr.write(done.stderr)
        raise SystemExit(done.returncode)
    return json.loads(done.stdout)


def closed_loop_check(
    store: Path, runs: list[int], n_runs: int, seed: int, profile: str
) -> tuple[pd.DataFrame, tuple[str, ...]]:
    """Run HOFLON (the shadow's models) on the logged runs' noise: its steps and the MV names."""
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.data.rollout import run_episodes
    from hoflon_cli.jobs.plants import resolve_plant
    from hoflon_cli.learn.aae import AdversarialAutoencoder
    from hoflon_cli.learn.critics import load_critic
    from hoflon_cli.store import ArtifactStore

    # the imported plant as the store knows it: its description's signals and loop rule
    plant = resolve_plant("r101-reactor", store)
    artifacts = ArtifactStore(store, create=False)
    critic = load_critic(artifacts.latest("critic", plant.id).path, plant=plant.id)
    aae = AdversarialAutoencoder.load(artifacts.latest("aae", plant.id).path, plant=plant.id)
    control = load_config(ControlConfig, plant, "control", profile=profile)
    # the behaviour PI's draws are the CSTR's: the plant is secretly the simulator
    agent = AfterBehaviourDraws(HoflonController(plant, critic, aae, control), POLY)
    seeds = np.random.SeedSequence(seed).spawn(n_runs)
    rngs = [np.random.default_rng(seeds[r]) for r in runs]
    return run_episodes(POLY, agent, rngs).to_pandas(runs), plant.spec.action_names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true", help="20 start-ups instead of 40")
    parser.add_argument("--workdir", type=Path, help="keep the CSV and store here")
    args = parser.parse_args(argv)
    n_runs, seed, profile = (20 if args.small else 40), 7, "quick"
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="hoflon-historian-"))
    workdir.mkdir(parents=True, exist_ok=True)
    csv_path, store = workdir / "historian.csv", workdir / "store"

    export_historian_csv(csv_path, n_runs, seed)
    print(f"wrote {csv_path} ({n_runs} start-ups, physical units, tag names)")
    imported = hoflon(
        store,
        "import-data",
        "--plant-spec",
        str(DESCRIPTION),
        "--input",
        str(csv_path),
        "--tag",
        "historian",
    )
    print(
        f"  -> {imported['artifact']}: {imported['rows']} rows, {imported['n_runs']} episodes,"
        f" units checked for {len(imported['units_checked'])} columns"
    )
    for command in ("train-critic", "train-aae"):
        trained = hoflon(store, command, "--plant", "r101-reactor", "--profile", profile)
        print(f"  -> {trained['artifact']}")
    shadow = hoflon(
        store,
        "shadow",
        "--plant",
        "r101-reactor",
        "--dataset",
        "historian",
        "--runs",
        "last:3",
        "--profile",
        profile,
    )
    summary = shadow["summary"]
    print(f"  -> {shadow['artifact']} ({', '.join(shadow['figures'])} in {shadow['path']})")
    for name, m in summary["actions"].items():
        print(
            f"     {name}: mean |a* - a| = {m['mean_abs_delta']:.3g} {m['unit']}, "
            f"{100 * m['fraction_different']:.0f}% of steps differ"
        )
    gain = summary["predicted_improvement"]
    print(
        f"     predicted improvement: mean Q̂(a*) - Q̂(a) = {gain:+.1f}; "
        f"far-off recommendations: {summary['phi']['n_far_off']} of {summary['n_steps']}"
    )

    runs = list(range(n_runs - 3, n_runs))
    frame = pd.read_parquet(Path(imported["path"]) / "data.parquet")
    logged = frame[frame["run_id"].isin(runs)].groupby("run_id")["reward"].sum().to_dict()
    closed, actions = closed_loop_check(store, runs, n_runs, seed, profile)
    hoflon_rewards = closed.groupby("run_id")["reward"].sum().to_dict()
    print("simulator check (same noise as the logged runs): cumulative reward")
    confirmed = True
    for run in runs:
        better = hoflon_rewards[run] > logged[run]
        confirmed &= better
        print(
            f"     run {run}: logged PI {logged[run]:8.1f}   HOFLON {hoflon_rewards[run]:8.1f}"
            f"   {'better' if better else 'NOT better'}"
        )
    # at k = 0 the closed loop stands in the logged state (same noise, nothing integrated yet):
    # there HOFLON's action must be the shadow's recommendation (one decision function)
    steps = pd.read_parquet(Path(shadow["path"]) / "steps.parquet")
    recommended = steps[steps["step"] == 0].set_index("run_id").loc[runs]
    taken = closed[closed["step"] == 0].set_index("run_id").loc[runs]
    same_start = np.allclose(
        recommended[[f"{a}_recommended" for a in actions]].to_numpy(),
        taken[list(actions)].to_numpy(),
        rtol=0.0,
        atol=1e-9,
    )
    print(
        "     at k = 0 (the logged state) HOFLON's action "
        + ("equals" if same_start else "DIFFERS from")
        + " the shadow's recommendation"
    )
    agrees = (gain is not None and gain > 0) == confirmed
    verdict = "confirmed" if agrees and same_start else "NOT confirmed"
    print(f"shadow mode's predicted improvement is {verdict} by the simulator")
    return 0 if verdict == "confirmed" else 1


if __name__ == "__main__":
    raise SystemExit(main())

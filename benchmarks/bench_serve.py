"""Benchmark: ``hoflon serve`` per sample — read → decide → write — against the virtual plant (JSON).

For each plant, a virtual plant runs in its own process (an asyncua server on 127.0.0.1,
stepping as soon as the service has written, no fault relay in between) and serves evaluation
episodes 0, 1, … of seed 0 until at least ``--samples`` samples are served; ``hoflon serve``'s
job serves each episode in control mode. Every figure comes from the session artifacts, i.e.
from the service's own clock, per sample:

* ``sample_ms``: from the start of the batched read that saw the trigger to the end of the
  batched write (read → decide → supervise → write);
* ``decide_ms``: the decision alone (one ``HoflonController.propose`` call), in the same run;
* ``opcua_ms``: ``sample_ms − decide_ms`` (the read, the supervisor, the write and the
  conversions: what going live adds to a decision);
* ``read_ms`` and ``write_ms`` on their own.

With ``--check-control`` the same episodes also run through ``evaluate`` (what ``hoflon
control`` runs) and the report says whether the actions and rewards agree to float precision
(no far-off gate and no move limit, so that nothing faults), and from which step on they differ
if they do; and the same against HOFLON fed the measurements rounded through physical units,
as the wire carries them (a measurement that moves by one unit in the last place on the way can
tip a near-tie in a decision; the virtual plant publishes, where one exists, the physical value
that converts back exactly). The tag map is the shipped one with
the far-off gate off, a decision budget of 5 s (a busy machine must not make samples late) and
no frozen-value check.

Usage::

    .venv/bin/python benchmarks/bench_serve.py --small                      # toy models, both plants
    .venv/bin/python benchmarks/bench_serve.py --store artifacts --plant paper --check-control

``--store`` needs a critic and an AAE of the plant (``make reproduce`` leaves full-size ones in
``artifacts``); without it a store is made in a temporary folder (``--small``: 5 runs and the
small profile; otherwise 100 runs and the shipped settings, which takes minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main", "run"]


def _tag_file(short: str, folder: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "live"))
    from conftest import dump_toml, shipped  # the tests' small TOML writer

    data = shipped(short)
    data["supervisor"].update(phi_threshold=math.inf, decision_budget_s=5.0)
    data["service"] = {"frozen_after": 0}
    path = folder / f"{short}-bench.toml"
    path.write_text(dump_toml(data))
    return path


def _plant_process(short: str, conn: Any) -> None:
    """The virtual plant's process: serve the episode asked for, hand back its trajectory."""
    from hoflon_cli.live.tagmap import plant_tag_map
    from hoflon_cli.live.virtual import PlantThread, VirtualPlant
    from hoflon_cli.plants import get_plant

    plant = get_plant(short)
    handle = PlantThread(VirtualPlant(plant, plant_tag_map(plant), n_steps=1, network=False))
    handle.__enter__()
    conn.send(handle.endpoint)
    while True:
        message = conn.recv()
        if message[0] == "episode":
            handle.restart(seed=0, episode=message[1], n_steps=message[2])
            conn.send("ready")
        elif message[0] == "trajectory":
            handle.wait_done(30)
            conn.send(handle.plant.trajectory())
        else:
            handle.stop()
            conn.send("bye")
            return


def _store(plant: Any, store: Path | None, small: bool, folder: Path) -> tuple[Path, str | None]:
    if store is not None:
        return store, None
    from hoflon_cli.jobs.data import generate
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.jobs.train import train

    root = folder / "store"
    profile = "small" if small else None
    generate(open_store(root), plant, runs=5 if small else 100, seed=0, jobs=1)
    for kind in ("critic", "aae"):
        train(open_store(root), plant, kind, profile=profile, seed=0)
    return root, profile


def _stats(values: Any) -> dict[str, float]:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return {
        "p50": round(float(np.percentile(values, 50)), 3),
        "p99": round(float(np.percentile(values, 99)), 3),
        "mean": round(float(values.mean()), 3),
        "max": round(float(values.max()), 3),
    }


def run(
    short: str, *, samples: int, store: Path | None, small: bool, check: bool
) -> dict[str, Any]:
    """One plant's figures (module docstring)."""
    import pandas as pd

    from hoflon_cli.jobs.serve import serve
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.live.opcua import ClientSecurity
    from hoflon_cli.plants import get_plant

    plant = get_plant(short)
    folder = Path(tempfile.mkdtemp(prefix=f"bench-serve-{short}-"))
    root, profile = _store(plant, store, small, folder)
    tags = _tag_file(short, folder)
    n_steps = plant.spec.n_steps
    episodes = math.ceil(samples / n_steps)
    context = multiprocessing.get_context("spawn")
    parent, child = context.Pipe()
    process = context.Process(target=_plant_process, args=(short, child), daemon=True)
    process.start()
    endpoint = parent.recv()
    frames, trajectories, started = [], [], time.perf_counter()
    for episode in range(episodes):
        parent.send(("episode", episode, n_steps))
        assert parent.recv() == "ready"
        result = serve(open_store(root), plant, endpoint=endpoint, tags=tags, mode="control",
                       security=ClientSecurity(insecure=True), profile=profile,
                       samples=n_steps, chunk_samples=50)  # fmt: skip
        frames.append(pd.read_parquet(result.artifact.path / "samples.parquet"))
        parent.send(("trajectory",))
        trajectories.append(parent.recv())
    wall = time.perf_counter() - started
    parent.send(("stop",))
    parent.recv()
    process.join(10)
    frame = pd.concat(frames, ignore_index=True)
    out: dict[str, Any] = {
        "plant": plant.id,
        "models": str(root)
        if store is not None
        else f"trained here ({profile or 'shipped'} profile)",
        "samples": int(len(frame)),
        "episodes": episodes,
        "fallback_samples": int((frame["mode"] == "fallback").sum()),
        "sample_ms": _stats(frame["sample_ms"]),
        "decide_ms": _stats(frame["decide_ms"]),
        "opcua_ms": _stats(frame["sample_ms"] - frame["decide_ms"]),
        "read_ms": _stats(frame["read_ms"]),
        "write_ms": _stats(frame["write_ms"]),
        "wall_s": round(wall, 1),
    }
    if check:
        out["same_as_control"] = _check(plant, root, profile, episodes, n_steps, trajectories)
    return out


class _Wire:
    """HOFLON fed the measurements as the wire carries them: physical units and back."""

    name = "hoflon-on-the-wire"

    def __init__(self, inner: Any, spec: Any) -> None:
        self.inner, self.spec = inner, spec

    @property
    def features(self) -> Any:
        return self.inner.features

    @property
    def step_log(self) -> Any:
        return self.inner.step_log

    def reset(self, rngs: Any) -> None:
        self.inner.reset(rngs)

    def params(self) -> Any:
        return self.inner.params()

    def act(self, observations: Any) -> Any:
        signals = self.spec.observations
        wire = np.stack([s.to_scaled(s.to_physical(observations[:, j]))
                         for j, s in enumerate(signals)], axis=1)  # fmt: skip
        return self.inner.act(wire)


def _compare(plant: Any, rollout: Any, trajectories: list[dict[str, Any]]) -> dict[str, Any]:
    names = list(plant.spec.action_names)
    da, dr, agree = 0.0, 0.0, []
    for episode, served in enumerate(trajectories):
        ref = rollout.frame[rollout.frame["run_id"] == episode]
        diff = np.abs(served["actions"] - ref[names].to_numpy()).max(axis=1)
        da = max(da, float(diff.max()))
        rel = np.abs(served["rewards"] - ref["reward"].to_numpy()) / np.maximum(
            1.0, np.abs(ref["reward"].to_numpy())
        )
        dr = max(dr, float(rel.max()))
        apart = np.flatnonzero(diff > 1e-9)
        agree.append(int(apart[0]) if len(apart) else len(diff))
    return {"max_abs_action_difference": da, "max_rel_reward_difference": dr,
            "steps_identical_per_episode": agree, "same": bool(da <= 1e-9 and dr <= 1e-9)}  # fmt: skip


def _check(plant: Any, root: Path, profile: str | None, episodes: int, n_steps: int,
           trajectories: list[dict[str, Any]]) -> dict[str, Any]:  # fmt: skip
    """``evaluate`` (what ``hoflon control`` runs) on the same episodes: same actions and rewards?

    Also against HOFLON fed the measurements rounded through physical units as on the wire:
    where the two differ, a one-ulp change of a measurement tipped a near-tie in a decision.
    """
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.jobs.control import control_settings
    from hoflon_cli.jobs.models import load_critic_and_aae, resolve_models
    from hoflon_cli.jobs.store import open_store

    settings = control_settings(plant, "hoflon", profile=profile)
    models = resolve_models(open_store(root), plant.spec, "hoflon")
    critic, aae = load_critic_and_aae(plant, models)
    plain = evaluate(plant, HoflonController(plant, critic, aae, settings), episodes, 0,
                     n_steps=n_steps)  # fmt: skip
    wire = evaluate(plant, _Wire(HoflonController(plant, critic, aae, settings), plant.spec),
                    episodes, 0, n_steps=n_steps)  # fmt: skip
    return {"control": _compare(plant, plain, trajectories),
            "control_on_wire_rounded_measurements": _compare(plant, wire, trajectories)}  # fmt: skip


def main() -> None:
    """Command-line entry point (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plant", choices=("poly", "paper", "both"), default="both")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--store", type=Path, default=None)
    parser.add_argument("--small", action="store_true", help="toy models (5 runs, small profile)")
    parser.add_argument("--check-control", action="store_true")
    args = parser.parse_args()
    plants = ("poly", "paper") if args.plant == "both" else (args.plant,)
    out = {
        "benchmark": "serve",
        "load_average_before": [round(x, 2) for x in os.getloadavg()],
        "results": [
            run(
                p,
                samples=args.samples,
                store=args.store,
                small=args.small,
                check=args.check_control,
            )
            for p in plants
        ],  # fmt: skip
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

"""Where the grade study loses reward: against the oracle by phase, and the critic's error on the
states HOFLON visits (JSON on stdout, a table on stderr).

Reads a store holding a grade study (``make reproduce-grades``): the newest evaluation rollouts
of every change (``control --transitions``) of HOFLON and of the oracle, and the critic HOFLON's
rollout names. For every change:

- **by phase**: HOFLON's reward minus the oracle's over steps ``0–39``, ``40–119`` and
  ``120–249`` (``--phases``), on the episodes both ran (the same evaluation streams, hence the
  same start states and noise);
- **critic error**: the critic a controller on that change uses (``jobs.models.for_change``) at
  HOFLON's visited rows, minus the discounted return that followed them in the episode
  (truncated at its end, as the critic's training targets are), as RMSE and bias, over all
  steps and over the first ``--early`` steps; and the same on the change's logged runs of the
  dataset (mostly training rows), where it has any.

Usage:
    .venv/bin/python benchmarks/grade_losses.py --store artifacts
    .venv/bin/python benchmarks/grade_losses.py --store /tmp/grades --episodes 5
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main"]


def _newest(store: Any, plant: Any, strategy: str) -> Any:
    """The newest evaluation rollout of every listed change by ``strategy``."""
    from hoflon_cli.jobs.report import rollout_strategy

    found = [
        a
        for a in store.list(kind="rollout", plant=plant.id)
        if "transitions" in a.config
        and a.config.get("purpose", "evaluation") == "evaluation"
        and rollout_strategy(a) == strategy
    ]
    if not found:
        raise SystemExit(f"error: the store has no rollout of every grade change by {strategy}")
    return max(found, key=lambda a: a.version)


def discounted(frame: Any, gamma: float) -> np.ndarray:
    """Each row's discounted return to the end of its run (``run_id`` groups, step order)."""
    out = np.zeros(len(frame))
    rewards = frame["reward"].to_numpy(dtype=np.float64)
    for rows in frame.groupby("run_id", sort=False).indices.values():
        acc = 0.0
        for k in rows[np.argsort(frame["step"].to_numpy()[rows])][::-1]:
            acc = rewards[k] + gamma * acc
            out[k] = acc
    return out


def _error(critic: Any, frame: Any, gamma: float, early: int) -> dict[str, float]:
    if not len(frame):
        return {}
    error = critic.predict(frame[list(critic.features)].to_numpy()) - discounted(frame, gamma)
    first = frame["step"].to_numpy() < early
    return {
        "rmse": float(np.sqrt(np.mean(error**2))),
        "bias": float(np.mean(error)),
        "bias_early": float(np.mean(error[first])) if first.any() else float("nan"),
    }


def analyse(store_path: Path, episodes: int, phases: list[int], early: int) -> dict[str, Any]:
    import pandas as pd

    from hoflon_cli.jobs.data import load_dataset
    from hoflon_cli.jobs.models import for_change, load_critic_and_aae, resolve_models
    from hoflon_cli.plants import PAPER
    from hoflon_cli.store import ArtifactStore

    store = ArtifactStore(store_path)
    hoflon, oracle = _newest(store, PAPER, "hoflon"), _newest(store, PAPER, "oracle")
    critic_id = next(p for p in hoflon.parents if "/critic/" in p)
    aae_id = next(p for p in hoflon.parents if "/aae/" in p)
    models = resolve_models(store, PAPER.spec, "hoflon", critic=critic_id, aae=aae_id)
    critic, _ = load_critic_and_aae(PAPER, models, select=False)
    gamma = float(models.critic.config["gamma"])  # the critic's training targets
    logged = load_dataset(store, models.dataset.id, PAPER.spec).frame
    steps = {
        name: pd.read_parquet(a.file("steps.parquet")) for name, a in (("h", hoflon), ("o", oracle))
    }
    edges = [*phases, PAPER.spec.n_steps]
    out: dict[str, Any] = {
        "hoflon": hoflon.id,
        "oracle": oracle.id,
        "critic": critic_id,
        "held_out": list(hoflon.config.get("held_out", [])),
        "changes": {},
    }
    for label in hoflon.config["transitions"]:
        change = PAPER.for_transition(label)
        h = steps["h"][steps["h"]["transition"] == label]
        o = steps["o"][steps["o"]["transition"] == label]
        common = sorted(set(h["episode"]) & set(o["episode"]))[:episodes]
        h_common, o_common = h[h["episode"].isin(common)], o[o["episode"].isin(common)]
        lost = {}
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):

            def phase(f: Any, lo: int = lo, hi: int = hi) -> float:
                part = f[(f["step"] >= lo) & (f["step"] < hi)]
                return float(part.groupby("episode")["reward"].sum().mean())

            lost[f"{lo}-{hi - 1}"] = phase(h_common) - phase(o_common)
        model = for_change(critic, change)
        visited = h[h["episode"].isin(sorted(set(h["episode"]))[:episodes])]
        runs = logged[logged["transition"] == label] if "transition" in logged else logged[:0]
        out["changes"][label] = {
            "episodes": len(common),
            "hoflon": float(h_common.groupby("episode")["reward"].sum().mean()),
            "oracle": float(o_common.groupby("episode")["reward"].sum().mean()),
            "lost_by_phase": lost,
            "critic_visited": _error(model, visited, gamma, early),
            "critic_logged": _error(model, runs, gamma, early),
        }
    return out


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    """Means over seen and held-out changes of every figure."""
    held = set(result["held_out"])
    summary = {}
    for name, keep in (("seen", lambda c: c not in held), ("held_out", lambda c: c in held)):
        rows = [v for c, v in result["changes"].items() if keep(c)]
        if not rows:
            continue
        phases = rows[0]["lost_by_phase"]
        summary[name] = {
            "changes": len(rows),
            "lost_by_phase": {
                p: float(np.mean([r["lost_by_phase"][p] for r in rows])) for p in phases
            },
            "critic_visited_rmse": float(np.mean([r["critic_visited"]["rmse"] for r in rows])),
            "critic_visited_bias": float(np.mean([r["critic_visited"]["bias"] for r in rows])),
            "critic_visited_bias_early": float(
                np.mean([r["critic_visited"]["bias_early"] for r in rows])
            ),
        }
        logged = [r["critic_logged"]["rmse"] for r in rows if r["critic_logged"]]
        if logged:
            summary[name]["critic_logged_rmse"] = float(np.mean(logged))
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--store", type=Path, default=Path("artifacts"))
    parser.add_argument("--episodes", type=int, default=3, help="episodes per change (at most)")
    parser.add_argument("--phases", type=int, nargs="+", default=[0, 40, 120])
    parser.add_argument("--early", type=int, default=40, help="the first steps of 'bias_early'")
    args = parser.parse_args()
    result = analyse(args.store, args.episodes, args.phases, args.early)
    result["summary"] = _summary(result)
    print(json.dumps(result, indent=2))
    head = f"{'change':7}{'HOFLON':>8}{'oracle':>8}" + "".join(
        f"{p:>10}" for p in next(iter(result["changes"].values()))["lost_by_phase"]
    )
    print(head + f"{'Q err rmse':>11}{'bias':>7}{'early':>7}{'logged':>8}", file=sys.stderr)
    for label, row in result["changes"].items():
        mark = "*" if label in result["held_out"] else " "
        visited, logged = row["critic_visited"], row["critic_logged"]
        print(
            f"{label:5}{mark} {row['hoflon']:8.0f}{row['oracle']:8.0f}"
            + "".join(f"{v:10.0f}" for v in row["lost_by_phase"].values())
            + f"{visited['rmse']:11.1f}{visited['bias']:7.1f}{visited['bias_early']:7.1f}"
            + (f"{logged['rmse']:8.1f}" if logged else f"{'—':>8}"),
            file=sys.stderr,
        )


if __name__ == "__main__":
    main()

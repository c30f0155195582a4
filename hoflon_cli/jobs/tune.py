"""The tune job: search the HOFLON controller's settings on validation episodes (Optuna TPE).

A search space (a TOML file, :func:`load_space`) names settings of ``[control]`` — the
objective's weights, the settled weights, the batched solver's budget … — each with a type and a
range. Every trial builds a :class:`~hoflon_cli.control.controller.HoflonController` with the
trial's settings laid on the base settings (the plant's ``[control]``, ``--profile`` and
``--config``), runs ``episodes`` closed-loop episodes through
:func:`hoflon_cli.evaluate.closed_loop.evaluate` with purpose **"validation"** (the streams
that choose weights; evaluation streams are never drawn) and scores the mean cumulative reward
over them (median, lowest and spread are recorded). Every trial meets the same validation
episodes, so trials differ by their settings only. A trial with an episode that did not finish
cleanly is ``failed``: the sampler learns nothing from it and it is never chosen.

Batches and determinism. Trials are asked in batches of ``batch_size`` (fixed, independent of
``jobs``). For batch b a fresh in-memory study is built from the finished trials of batches
0 … b−1, with a :class:`optuna.samplers.TPESampler` seeded from ``(seed, b)`` and the
constant liar on; the batch's trials are asked one after another (each sees the ones asked
before it as running), evaluated in parallel (joblib workers or a Dask cluster:
:func:`hoflon_cli.parallel.run_chunks`) and recorded in order. A trial's settings are thus a
function of the seed, its batch and the results of earlier batches only, and its result a
function of its settings: the same seed gives the same study whatever ``jobs`` or the backend.

Why a stored trials table and not Optuna's storage. The study lives in the artifact as
``trials.parquet`` (one row per trial: its settings, mean/median/lowest reward, episodes that
failed) and is replayed into an in-memory study when needed (:func:`replay_study`). Optuna's
RDB and journal storages record wall-clock times and are written as the study runs, so they
would break the store's rules (same seed → same bytes; nothing half-written); a table also
reads without Optuna.

Resuming. ``resume=REF`` continues the study of a tuning artifact with more trials and commits
a new artifact holding all of them (the old one is its parent). The space, the base settings,
the models, the episodes, the seed and the batch size are the stored ones. Because a batch
depends only on earlier batches, resuming gives the trials that running them all at once
gives, trial for trial and byte for byte (``trials.parquet``), also when the earlier run
stopped inside a batch: that batch is asked again from the same state, and its stored trials
must come out as stored (otherwise — another Optuna version, say — the resume is refused).
Not guaranteed: the same study across Optuna versions, or across library versions that change
an episode's numbers (numba, XGBoost, torch).

The artifact (kind ``tuning``, no wall times: same seed, same bytes): ``trials.parquet``,
``episodes.parquet`` (each trial's reward in each episode), ``space.toml``, ``config.toml``
(the best trial's complete ``[control]`` table, for ``hoflon control --config``), ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.models import ModelChoice, load_critic_and_aae, resolve_models
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.jobs.tune_space import (
    SearchSpace,
    apply_settings,
    check_config_path,
    control_toml,
    load_space,
    write_config_file,
)
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "TuneResult",
    "replay_study",
    "tune",
    "DEFAULT_BATCH_SIZE",
    "DEFAULT_EPISODES",
    "DEFAULT_STARTUP_TRIALS",
]

DEFAULT_EPISODES = 4
"""Validation episodes per trial when ``--episodes`` is not given."""
DEFAULT_BATCH_SIZE = 4
"""Trials asked together (constant liar) and evaluated in parallel; independent of ``jobs``."""
DEFAULT_STARTUP_TRIALS = 10
"""Trials drawn at random (seeded) before TPE models the results."""
TUNE_SPAWN_KEY = 0x74756E65
"""First entry of the sampler seeds' spawn key ("tune"): disjoint from the episode streams."""


# ------------------------------------------------------------------------------------ the study


def _sampler_seed(seed: int, batch: int) -> int:
    state = np.random.SeedSequence(int(seed), spawn_key=(TUNE_SPAWN_KEY, int(batch)))
    return int(state.generate_state(1)[0])


@contextmanager
def _quiet_optuna() -> Iterator[Any]:
    import optuna

    level = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            yield optuna
    finally:
        optuna.logging.set_verbosity(level)


def replay_study(
    space: SearchSpace, trials: Any, *, seed: int = 0, batch: int = 0, startup: int = 10
) -> Any:
    """An in-memory Optuna study holding the finished trials of a trials table.

    Its sampler is the TPE sampler of batch ``batch`` (seeded from ``(seed, batch)``, the
    constant liar on), so ``study.ask`` gives what the next batch of the search would.
    """
    import optuna

    sampler = optuna.samplers.TPESampler(
        seed=_sampler_seed(seed, batch), n_startup_trials=startup, multivariate=True,
        constant_liar=True,
    )  # fmt: skip
    study = optuna.create_study(direction="maximize", sampler=sampler)
    distributions = space.distributions()
    for row in trials.to_dict("records"):
        params = {name: _plain(row[name]) for name in distributions}
        complete = row["state"] == "complete"
        study.add_trial(
            optuna.trial.create_trial(
                state=optuna.trial.TrialState.COMPLETE
                if complete
                else optuna.trial.TrialState.FAIL,
                value=float(row["reward_mean"]) if complete else None,
                params=params,
                distributions=distributions,
            )
        )
    return study


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def _ask_batch(
    space: SearchSpace, finished: Any, batch: int, size: int, seed: int, startup: int
) -> list[dict[str, Any]]:
    """The ``size`` trials of batch ``batch``, asked after the trials ``finished`` (earlier batches)."""
    with _quiet_optuna():
        study = replay_study(space, finished, seed=seed, batch=batch, startup=startup)
        distributions = space.distributions()
        return [
            {k: _plain(v) for k, v in study.ask(distributions).params.items()} for _ in range(size)
        ]


# ------------------------------------------------------------------------------------ one trial


def _run_trial(
    plant: PlantDefinition,
    critic: Any,
    aae: Any,
    settings: Any,
    episodes: int,
    seed: int,
    steps: int | None,
) -> dict[str, Any]:
    """One trial: ``episodes`` validation episodes of HOFLON with ``settings`` (a worker task)."""
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate.closed_loop import evaluate

    controller = HoflonController(plant, critic, aae, settings)
    rollout = evaluate(plant, controller, episodes, seed, n_steps=steps, purpose="validation")
    table = rollout.episodes
    if "cumulative_reward" in table.columns:  # absent only when every episode failed
        rewards = table["cumulative_reward"].astype(float).tolist()
    else:
        rewards = [float("nan")] * len(table)
    return {
        "run_id": table["run_id"].astype(int).tolist(),
        "status": table["status"].tolist(),
        "cumulative_reward": rewards,
    }


def _trial_row(
    number: int, batch: int, params: dict[str, Any], outcome: dict[str, Any]
) -> dict[str, Any]:
    ok = [r for r, s in zip(outcome["cumulative_reward"], outcome["status"], strict=True)
          if s == "ok"]  # fmt: skip
    rewards = np.array(ok if ok else [np.nan])  # nan figures when every episode failed
    n_not_ok = len(outcome["status"]) - len(ok)
    row: dict[str, Any] = {
        "trial": number,
        "batch": batch,
        "state": "complete" if ok and not n_not_ok else "failed",
        "reward_mean": float(np.mean(rewards)),
        "reward_median": float(np.median(rewards)),
        "reward_min": float(np.min(rewards)),
        "reward_std": float(np.std(rewards)),
        "n_ok": len(ok),
        "n_not_ok": n_not_ok,
    }
    row.update(params)
    return row


# ------------------------------------------------------------------------------------ the job


@dataclass(frozen=True)
class TuneResult:
    """A committed tuning artifact."""

    artifact: Artifact
    trials: Any
    """The trials table (one row per trial, all of them, also those of a resumed study)."""
    best: dict[str, Any] | None
    """The best trial: its number, rewards and settings (None if every trial failed)."""
    n_new: int
    """Trials run by this call."""
    config_path: Path | None
    """Where ``write_config`` put the best settings, if asked."""


@dataclass(frozen=True)
class _Study:
    """What a study keeps from one run to its resumption."""

    space: SearchSpace
    base: Any
    models: ModelChoice
    episodes: int
    seed: int
    steps: int | None
    batch_size: int
    startup: int
    trials: Any
    episode_rows: Any
    parent: Artifact | None
    base_options: dict[str, Any]


def _new_study(store: ArtifactStore, plant: PlantDefinition, options: dict[str, Any]) -> _Study:
    import pandas as pd

    from hoflon_cli.jobs.control import control_settings

    base = control_settings(
        plant, "hoflon", config_path=options["config_path"], profile=options["profile"]
    )
    space = load_space(options["space"], plant, base)
    models = resolve_models(store, plant.spec, "hoflon", artifact=options["artifact"] or "latest",
                            critic=options["critic"], aae=options["aae"])  # fmt: skip
    return _Study(
        space=space,
        base=base,
        models=models,
        episodes=options["episodes"] or DEFAULT_EPISODES,
        seed=options["seed"] if options["seed"] is not None else 0,
        steps=options["steps"],
        batch_size=options["batch_size"] or DEFAULT_BATCH_SIZE,
        startup=DEFAULT_STARTUP_TRIALS
        if options["startup_trials"] is None
        else options["startup_trials"],  # fmt: skip
        trials=pd.DataFrame(),
        episode_rows=pd.DataFrame(),
        parent=None,
        base_options={k: options[k] for k in ("config_path", "profile")},
    )


_KEPT = {  # option -> (key in the stored config, how the option reads)
    "episodes": ("n_episodes", "--episodes"),
    "seed": ("seed", "--seed"),
    "steps": ("n_steps_option", "--steps"),
    "batch_size": ("batch_size", "--batch-size"),
    "startup_trials": ("startup_trials", "--startup-trials"),
}


def _resumed_study(
    store: ArtifactStore, plant: PlantDefinition, ref: str, options: dict[str, Any]
) -> _Study:
    import pandas as pd

    from hoflon_cli.control.config import control_config_from_dict

    parent = store.resolve(ref, kind="tuning", plant=plant.spec.id)
    stored = parent.config
    for name in ("artifact", "critic", "aae", "config_path", "profile", "space"):
        if options[name] is not None:
            flag = name.replace("_path", "")
            raise HoflonError(f"--resume keeps the study's {flag}: drop --{flag}")
    for name, (key, flag) in _KEPT.items():
        if options[name] is not None and options[name] != stored[key]:
            raise HoflonError(
                f"{flag} {options[name]} differs from the study's {stored[key]} in {parent.id} "
                "(a resumed study keeps it)"
            )
    base = control_config_from_dict(stored["base_control"])
    space = load_space(parent.file("space.toml"), plant, base)
    space = dataclasses.replace(space, source=stored["space_source"])
    ids = stored["artifacts"]
    models = resolve_models(store, plant.spec, "hoflon", critic=ids["critic"], aae=ids["aae"])
    return _Study(
        space=space,
        base=base,
        models=models,
        episodes=stored["n_episodes"],
        seed=stored["seed"],
        steps=stored["n_steps_option"],
        batch_size=stored["batch_size"],
        startup=stored["startup_trials"],
        trials=pd.read_parquet(parent.file("trials.parquet")),
        episode_rows=pd.read_parquet(parent.file("episodes.parquet")),
        parent=parent,
        base_options=stored["base_options"],
    )


@contextmanager
def _cluster(backend: str, scheduler: str | None, jobs: int) -> Iterator[str | None]:
    """One local Dask cluster for the whole search (not one per batch)."""
    if backend != "dask" or scheduler is not None:
        yield scheduler
        return
    try:
        from dask.distributed import LocalCluster
    except ImportError:
        raise HoflonError(
            "--backend dask needs the distributed extra: pip install 'hoflon[distributed]'"
        ) from None
    cluster = LocalCluster(
        n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None
    )
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def tune(
    store: ArtifactStore,
    plant: PlantDefinition,
    *,
    trials: int,
    space: str | Path | None = None,
    artifact: str | None = None,
    critic: str | None = None,
    aae: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    batch_size: int | None = None,
    startup_trials: int | None = None,
    config_path: Path | None = None,
    profile: str | None = None,
    steps: int | None = None,
    resume: str | None = None,
    write_config: Path | None = None,
    tag: str | None = None,
    progress: ProgressFactory = no_progress,
) -> TuneResult:
    """Run ``trials`` more trials of a search on validation episodes and commit the study.

    Options left None take their defaults (``DEFAULT_*``), or, with ``resume``, the stored
    study's values; a value that differs from the stored one is refused.

    Raises:
        HoflonError: A bad space or option, missing models, a store that cannot take the
            artifact, an unwritable ``write_config`` folder (all before the first trial).
    """
    import pandas as pd

    from hoflon_cli.parallel import check_backend, run_chunks

    counts = {"trials": trials, "episodes": episodes, "jobs": jobs, "steps": steps,
              "batch-size": batch_size}  # fmt: skip
    for name, value in counts.items():
        if value is not None and value < 1:
            raise HoflonError(f"--{name} must be at least 1, got {value}")
    if startup_trials is not None and startup_trials < 0:
        raise HoflonError(f"--startup-trials must not be negative, got {startup_trials}")
    check_backend(backend, scheduler)
    check_config_path(write_config)
    options = {
        "space": space, "artifact": artifact, "critic": critic, "aae": aae, "seed": seed,
        "episodes": episodes,
        "steps": steps, "batch_size": batch_size, "startup_trials": startup_trials,
        "config_path": config_path, "profile": profile,
    }  # fmt: skip
    spec = plant.spec
    study = (
        _new_study(store, plant, options)
        if resume is None
        else _resumed_study(store, plant, resume, options)
    )
    commit = Commit(store, "tuning", spec.id, tag)
    loaded: dict[str, tuple[Any, Any]] = {}
    rows = study.trials.to_dict("records")
    episode_rows = study.episode_rows.to_dict("records")
    total = len(rows) + trials
    size = study.batch_size
    with (
        progress(f"{spec.short}: tune trials", trials) as advance,
        _cluster(backend, scheduler, jobs) as address,
    ):
        while len(rows) < total:
            batch, done = divmod(len(rows), size)
            finished = pd.DataFrame(rows[: batch * size])
            asked = _ask_batch(study.space, finished, batch, size, study.seed, study.startup)
            for k, params in enumerate(asked[:done]):  # a batch the earlier run stopped inside
                stored = {n: _plain(rows[batch * size + k][n]) for n in params}
                if stored != params:
                    raise HoflonError(
                        f"cannot resume {study.parent.id if study.parent else 'the study'}: "
                        f"trial {batch * size + k} replays as {params}, stored {stored} "
                        "(another Optuna version?)"
                    )
            todo = asked[done : done + total - len(rows)]
            settings = [apply_settings(study.base, params) for params in todo]
            tasks = []
            for s in settings:
                if s.manifold_pass not in loaded:
                    loaded[s.manifold_pass] = load_critic_and_aae(
                        plant, study.models, manifold_pass=s.manifold_pass
                    )
                critic, aae = loaded[s.manifold_pass]
                tasks.append((plant, critic, aae, s, study.episodes, study.seed, study.steps))
            outcomes = run_chunks(_run_trial, tasks, jobs=jobs, backend=backend, scheduler=address)
            for params, outcome in zip(todo, outcomes, strict=True):
                number = len(rows)
                rows.append(_trial_row(number, batch, params, outcome))
                episode_rows += [
                    {"trial": number, "run_id": r, "status": s, "cumulative_reward": v}
                    for r, s, v in zip(
                        outcome["run_id"],
                        outcome["status"],
                        outcome["cumulative_reward"],
                        strict=True,
                    )  # fmt: skip
                ]
                best = _best(rows)
                advance(
                    1, trial=number, reward=rows[-1]["reward_mean"],
                    best=best["reward_mean"] if best else float("nan"),
                )  # fmt: skip
    table = pd.DataFrame(rows)
    episodes_table = pd.DataFrame(episode_rows)
    best = _best(rows)
    return _commit(
        commit, plant, study, table, episodes_table, best, trials, write_config,
        jobs=jobs, backend=backend,
    )  # fmt: skip


def _best(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    complete = [r for r in rows if r["state"] == "complete"]
    if not complete:
        return None
    return max(complete, key=lambda r: (r["reward_mean"], -r["trial"]))


def _command(plant: PlantDefinition, study: _Study, n_trials: int) -> str:
    """The ``hoflon tune`` command that runs this study from scratch."""
    parts = [
        "hoflon tune", f"--plant {plant.short}", f"--critic {study.models.critic.id}",  # type: ignore[union-attr]
        f"--aae {study.models.aae.id}",  # type: ignore[union-attr]
        f"--space {study.space.source}", f"--trials {n_trials}", f"--episodes {study.episodes}",
        f"--seed {study.seed}", f"--batch-size {study.batch_size}",
        f"--startup-trials {study.startup}",
    ]  # fmt: skip
    if study.steps is not None:
        parts.append(f"--steps {study.steps}")
    if study.base_options.get("profile"):
        parts.append(f"--profile {study.base_options['profile']}")
    if study.base_options.get("config_path"):
        parts.append(f"--config {study.base_options['config_path']}")
    return " ".join(parts)


def _commit(
    commit: Commit,
    plant: PlantDefinition,
    study: _Study,
    table: Any,
    episodes_table: Any,
    best: dict[str, Any] | None,
    n_new: int,
    write_config: Path | None,
    *,
    jobs: int,
    backend: str,
) -> TuneResult:
    import optuna

    from hoflon_cli.config import config_to_dict

    names = [p.name for p in study.space.parameters]
    command = _command(plant, study, len(table))
    best_entry = None
    config_text = None
    if best is not None:
        chosen = {n: _plain(best[n]) for n in names}
        settings = apply_settings(study.base, chosen)
        best_entry = {
            "trial": int(best["trial"]),
            **{k: float(best[k]) for k in ("reward_mean", "reward_median", "reward_min")},
            "settings": chosen,
        }
        config_text = control_toml(config_to_dict(settings), _header(
            plant, best_entry, study, len(table), command, names
        ))  # fmt: skip
    summary = {
        "plant": plant.spec.id,
        "n_trials": len(table),
        "n_failed": int((table["state"] != "complete").sum()),
        "best": best_entry,
        "command": command,
        "purpose": "validation",
    }
    run_config = {
        "plant": plant.spec.id,
        "space": [p.to_dict() for p in study.space.parameters],
        "space_source": study.space.source,
        "base_control": config_to_dict(study.base),
        "base_options": {
            k: (str(v) if v is not None else None) for k, v in study.base_options.items()
        },  # fmt: skip
        "artifacts": study.models.ids(),
        "n_trials": len(table),
        "n_episodes": study.episodes,
        "n_steps_option": study.steps,
        "n_steps": study.steps or plant.spec.n_steps,
        "seed": study.seed,
        "batch_size": study.batch_size,
        "startup_trials": study.startup,
        "purpose": "validation",
        "sampler": "optuna TPESampler(multivariate, constant_liar), seeded per batch",
        "command": command,
    }

    def fill(writer: Any) -> None:
        table.to_parquet(writer.path / "trials.parquet", index=False)
        episodes_table.to_parquet(writer.path / "episodes.parquet", index=False)
        (writer.path / "space.toml").write_text(study.space.text, encoding="utf-8")
        if config_text is not None:
            (writer.path / "config.toml").write_text(config_text, encoding="utf-8")
        (writer.path / "summary.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        writer.metrics.update(
            {"n_trials": len(table), "n_failed": summary["n_failed"], "best": best_entry}
        )
        writer.extra.update(
            {"optuna": optuna.__version__, "resumed_from": study.parent.id if study.parent
             else None, "n_new_trials": n_new, "jobs": jobs, "backend": backend}
        )  # fmt: skip

    parents = [a.id for a in (study.models.critic, study.models.aae, study.models.dataset) if a]
    if study.parent is not None:
        parents.append(study.parent.id)
    art = commit.write(fill, config=run_config, seed=study.seed, parents=parents)
    written = None
    if write_config is not None and config_text is not None:
        written = write_config_file(write_config, config_text)
    return TuneResult(art, table, best_entry, n_new, written)


def _header(
    plant: PlantDefinition,
    best: dict[str, Any],
    study: _Study,
    n_trials: int,
    command: str,
    names: list[str],
) -> list[str]:
    """The comment lines on top of the chosen ``config.toml``."""
    return [
        f"HOFLON settings for {plant.spec.id} chosen by hoflon tune: trial {best['trial']} of "
        f"{n_trials}, mean reward {best['reward_mean']:.6g} (median {best['reward_median']:.6g}, "
        f"lowest {best['reward_min']:.6g})",
        f"over {study.episodes} validation episodes (seed {study.seed}; evaluation streams "
        f"never drawn), models {', '.join(study.models.ids().values())}.",
        f"Redo: {command}",
        f"Tuned: {', '.join(names)}; every other key is a setting the trials started from.",
        "Use: hoflon control --plant " + plant.short + " --config THIS_FILE",
    ]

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
cleanly, or that raises, is ``failed``: the sampler learns nothing from it and it is never
chosen.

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
gives, trial for trial and byte for byte (``trials.parquet``). A stored study ends inside a
batch when its trial count is not a multiple of the batch size (3 trials in batches of 2):
that batch is asked again from the same state, and its stored trials must come out as stored
(otherwise — another Optuna version, say — the resume is refused). Not guaranteed: the same
study across Optuna versions, or across library versions that change an episode's numbers
(numba, XGBoost, torch).

Failures and interruption. A trial that raises (or whose values make no valid config) is a
failed trial with a one-line reason in the ``error`` column (:mod:`hoflon_cli.jobs.tune_study`);
the search goes on. On ``KeyboardInterrupt`` the trials of the batches that finished are
committed as a complete tuning artifact (``"interrupted": true`` in its summary; the trials of
the batch that was running are dropped) and :class:`TuneInterrupted` says how to resume it;
before any batch finished nothing is stored and the interrupt goes on up. The commit is the
store's staged one: an interrupt during it leaves nothing half-written. With every trial
failed, ``write_config`` is not written and the call raises after storing the study (so it can
be resumed).

The artifact (kind ``tuning``, no wall times: same seed, same bytes): ``trials.parquet``,
``episodes.parquet`` (each trial's reward in each episode), ``space.toml``, ``config.toml``
(the best trial's ``[control]`` table, every setting with a value, for
``hoflon control --config``), ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.models import ModelChoice, load_critic_and_aae, resolve_models
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.jobs.tune_space import (
    SearchSpace,
    apply_settings,
    check_config_path,
    control_toml,
    file_settings,
    load_space,
    write_config_file,
)
from hoflon_cli.jobs.tune_study import (
    ask_batch,
    best_row,
    build_settings,
    failed_outcome,
    plain,
    replay_study,
    run_trial,
    trial_row,
)
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "TuneResult",
    "TuneInterrupted",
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
"""Complete trials TPE waits for before it models the results (its draws until then are random)."""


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
    transitions: list[str] | None = None
    """The grade changes every trial runs (``--transitions``), or None: the plant's own."""


def _new_study(store: ArtifactStore, plant: PlantDefinition, options: dict[str, Any]) -> _Study:
    import pandas as pd

    from hoflon_cli.jobs.control import control_settings

    base = control_settings(
        plant, "hoflon", config_path=options["config_path"], profile=options["profile"]
    )
    config_path = options["config_path"]
    space = load_space(options["space"], plant, base)
    models = resolve_models(store, plant.spec, "hoflon", artifact=options["artifact"] or "latest",
                            critic=options["critic"], aae=options["aae"])  # fmt: skip
    transitions = _logged(options["transitions"], plant, models)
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
        base_options={  # a path as the redo command needs it from any folder
            "config_path": str(Path(config_path).resolve()) if config_path else None,
            "profile": options["profile"],
        },
        transitions=transitions,
    )


_KEPT = {  # option -> (key in the stored config, how the option reads)
    "episodes": ("n_episodes", "--episodes"),
    "seed": ("seed", "--seed"),
    "steps": ("n_steps_option", "--steps"),
    "batch_size": ("batch_size", "--batch-size"),
    "startup_trials": ("startup_trials", "--startup-trials"),
    "transitions": ("transitions", "--transitions"),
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
    ids = stored["artifacts"]
    models = resolve_models(store, plant.spec, "hoflon", critic=ids["critic"], aae=ids["aae"])
    options = {**options, "transitions": _logged(options["transitions"], plant, models)}
    for name, (key, flag) in _KEPT.items():
        if options[name] is not None and options[name] != stored.get(key):
            shown = {n: ",".join(v) if isinstance(v, list) else v  # a list of changes
                     for n, v in (("ours", options[name]), ("theirs", stored.get(key)))}  # fmt: skip
            raise HoflonError(
                f"{flag} {shown['ours']} differs from the study's {shown['theirs']} in "
                f"{parent.id} (a resumed study keeps it)"
            )
    base = control_config_from_dict(stored["base_control"])
    space = load_space(parent.file("space.toml"), plant, base)
    space = dataclasses.replace(space, source=stored["space_source"])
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
        transitions=stored.get("transitions"),
    )


def _cluster(backend: str, scheduler: str | None, jobs: int) -> AbstractContextManager[Any]:
    """One local Dask cluster for the whole search (not one per batch)."""
    from hoflon_cli.parallel import dask_scheduler

    return dask_scheduler(jobs, scheduler) if backend == "dask" else nullcontext(scheduler)


class TuneInterrupted(HoflonError):
    """The search was interrupted after a batch finished: the finished batches are stored.

    Attributes:
        artifact: The tuning artifact holding the finished batches (``"interrupted": true``).
        resume_command: The ``hoflon tune --resume`` command that runs the trials left.
    """

    exit_code = 130

    def __init__(self, message: str, artifact: Artifact, resume_command: str) -> None:
        super().__init__(message)
        self.artifact = artifact
        self.resume_command = resume_command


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
    transitions: str | None = None,
) -> TuneResult:
    """Run ``trials`` more trials of a search on validation episodes and commit the study.

    ``transitions`` (``"all"``, ``"logged"``: the changes the models' dataset has runs of, or
    ``"A-D,C-F"``; a plant with grades) scores every trial on
    ``episodes`` validation episodes of each listed grade change (the mean over all of them):
    settings for one controller of several changes.

    Options left None take their defaults (``DEFAULT_*``), or, with ``resume``, the stored
    study's values; a value that differs from the stored one is refused.

    Raises:
        HoflonError: A bad space or option, missing models, a store that cannot take the
            artifact, an unwritable ``write_config`` folder (all before the first trial); or,
            after the study is stored, ``write_config`` given and no trial finished.
        TuneInterrupted: ``KeyboardInterrupt`` after a batch finished (the finished batches
            are stored). A ``KeyboardInterrupt`` before that stores nothing and is re-raised.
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
        "episodes": episodes, "transitions": _changes(plant, transitions),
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
    changes = [plant.for_transition(t) for t in study.transitions] if study.transitions else plant
    per_trial = study.episodes * (len(study.transitions) if study.transitions else 1)
    loaded: dict[str, tuple[Any, Any]] = {}
    rows = study.trials.to_dict("records")
    episode_rows = study.episode_rows.to_dict("records")
    total = len(rows) + trials
    size = study.batch_size
    kept = (len(rows), len(episode_rows))  # what the finished batches hold
    try:
        with (
            progress(f"{spec.short}: tune trials", trials) as advance,
            _cluster(backend, scheduler, jobs) as address,
        ):
            while len(rows) < total:
                batch, done = divmod(len(rows), size)
                finished = pd.DataFrame(rows[: batch * size])
                asked = ask_batch(study.space, finished, batch, size, study.seed, study.startup)
                _check_replay(study, rows, asked[:done], batch * size)
                todo = asked[done : done + total - len(rows)]
                built = [build_settings(study.base, params) for params in todo]
                tasks = []
                for s, _ in built:
                    if s is None:
                        continue
                    if s.manifold_pass not in loaded:
                        loaded[s.manifold_pass] = load_critic_and_aae(
                            plant, study.models, manifold_pass=s.manifold_pass, select=False
                        )
                    critic, aae = loaded[s.manifold_pass]
                    tasks.append((changes, critic, aae, s, study.episodes, study.seed,
                                  study.steps))  # fmt: skip
                results = iter(
                    run_chunks(run_trial, tasks, jobs=jobs, backend=backend, scheduler=address)
                )
                for params, (s, reason) in zip(todo, built, strict=True):
                    outcome = next(results) if s is not None else failed_outcome(
                        per_trial, reason or "invalid settings"
                    )  # fmt: skip
                    number = len(rows)
                    rows.append(trial_row(number, batch, params, outcome))
                    episode_rows += _episode_rows(number, outcome)
                    best = best_row(rows)
                    advance(
                        1, trial=number, reward=rows[-1]["reward_mean"],
                        best=best["reward_mean"] if best else float("nan"),
                    )  # fmt: skip
                kept = (len(rows), len(episode_rows))
    except KeyboardInterrupt:
        if kept[0] == len(study.trials):  # no batch finished: nothing to store
            raise
        del rows[kept[0] :], episode_rows[kept[1] :]
        art = _commit(
            commit, plant, study, pd.DataFrame(rows), pd.DataFrame(episode_rows), best_row(rows),
            len(rows) - len(study.trials), None, jobs=jobs, backend=backend, interrupted=True,
        ).artifact  # fmt: skip
        command = shlex.join(
            ["hoflon", "--store", str(Path(store.root).resolve()), "tune", "--plant",
             plant.short, "--resume", art.id,
             "--trials", str(total - len(rows))]
        )  # fmt: skip
        unwritten = f"; {write_config} not written" if write_config is not None else ""
        raise TuneInterrupted(
            f"interrupted: kept the {len(rows)} trials of the finished batches as {art.id}"
            f"{unwritten}; to run the {total - len(rows)} left: {command}",
            art,
            command,
        ) from None
    result = _commit(
        commit, plant, study, pd.DataFrame(rows), pd.DataFrame(episode_rows), best_row(rows),
        trials, write_config, jobs=jobs, backend=backend,
    )  # fmt: skip
    if write_config is not None and result.best is None:
        raise HoflonError(
            f"no trial finished: {write_config} was not written (the study is stored as "
            f"{result.artifact.id}; --resume it to run more trials)"
        )
    return result


def _changes(plant: PlantDefinition, text: str | None) -> list[str] | None:
    """The labels of ``--transitions`` (checked), or None without it."""
    if text is None:
        return None
    if plant.grades is None:
        raise HoflonError(
            f"plant {plant.short} has no grades: --transitions is for a plant with grade "
            "changes (paper)"
        )
    if text.strip().lower() == "logged":  # resolved with the models (_logged)
        return ["logged"]
    return [t.label for t in plant.grades.parse_list(text)]


def _logged(
    transitions: list[str] | None, plant: PlantDefinition, models: ModelChoice
) -> list[str] | None:
    """``--transitions logged``: the changes the models' dataset has runs of (its held-out
    changes never among them), in its order; any other list as it is."""
    from hoflon_cli.jobs.data import dataset_transitions

    if transitions != ["logged"]:
        return transitions
    if models.dataset is None:
        raise HoflonError("--transitions logged needs models whose dataset is in the store")
    return list(dataset_transitions(models.dataset, plant))


def _check_replay(
    study: _Study, rows: list[dict[str, Any]], asked: list[dict[str, Any]], first: int
) -> None:
    """Refuse a resume whose stored trials of a batch it stopped inside do not replay."""
    for k, params in enumerate(asked):
        stored = {n: plain(rows[first + k][n]) for n in params}
        if stored != params:
            raise HoflonError(
                f"cannot resume {study.parent.id if study.parent else 'the study'}: "
                f"trial {first + k} replays as {params}, stored {stored} "
                "(another Optuna version?)"
            )


def _episode_rows(number: int, outcome: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        {"trial": number, "run_id": r, "status": s, "cumulative_reward": v}
        for r, s, v in zip(
            outcome["run_id"], outcome["status"], outcome["cumulative_reward"], strict=True
        )
    ]


def _command(plant: PlantDefinition, study: _Study, n_trials: int) -> str:
    """The ``hoflon tune`` command that runs this study from scratch (shell-quoted)."""
    parts = [
        "hoflon", "tune", "--plant", plant.short,
        "--critic", study.models.critic.id,  # type: ignore[union-attr]
        "--aae", study.models.aae.id,  # type: ignore[union-attr]
        "--space", study.space.source, "--trials", str(n_trials),
        "--episodes", str(study.episodes), "--seed", str(study.seed),
        "--batch-size", str(study.batch_size), "--startup-trials", str(study.startup),
    ]  # fmt: skip
    if study.steps is not None:
        parts += ["--steps", str(study.steps)]
    if study.transitions:
        parts += ["--transitions", ",".join(study.transitions)]
    if study.base_options.get("profile"):
        parts += ["--profile", str(study.base_options["profile"])]
    if study.base_options.get("config_path"):
        parts += ["--config", str(study.base_options["config_path"])]
    return shlex.join(parts)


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
    interrupted: bool = False,
) -> TuneResult:
    import optuna

    from hoflon_cli.config import config_to_dict

    names = [p.name for p in study.space.parameters]
    command = _command(plant, study, len(table))
    best_entry = None
    config_text = None
    if best is not None:
        chosen = {n: plain(best[n]) for n in names}
        settings = apply_settings(study.base, chosen)
        best_entry = {
            "trial": int(best["trial"]),
            **{k: float(best[k]) for k in ("reward_mean", "reward_median", "reward_min")},
            "settings": chosen,
        }
        config_text = control_toml(config_to_dict(file_settings(settings)), _header(
            plant, best_entry, study, len(table), command, names
        ))  # fmt: skip
    summary = {
        "plant": plant.spec.id,
        "n_trials": len(table),
        "n_failed": int((table["state"] != "complete").sum()),
        "best": best_entry,
        "command": command,
        "purpose": "validation",
        "interrupted": interrupted,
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
    if study.transitions:
        run_config["transitions"] = list(study.transitions)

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

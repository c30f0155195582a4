"""The study of ``hoflon tune``: asking a batch of trials, running one trial, scoring it.

The sampler side (:func:`replay_study`, :func:`ask_batch`) rebuilds an in-memory Optuna study
from the finished trials of a trials table and asks the next batch from it; the trial side
(:func:`run_trial`, :func:`trial_row`) runs one trial's validation episodes and turns them into
a row of the trials table. A trial whose settings cannot be built, or whose evaluation raises
(a solver, a NaN, numba, a config the search made at an extreme), is a *failed* trial with its
reason, a short line of the exception's type and first line of its message, recorded in the
table's ``error`` column: the same settings fail the same way, the sampler is told the trial
failed (it learns no value from it) and it is never chosen. ``KeyboardInterrupt`` and
``SystemExit`` are not caught here (:func:`hoflon_cli.jobs.tune.tune` keeps the finished
batches of an interrupted search).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from hoflon_cli.jobs.tune_space import SearchSpace, apply_settings
from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "replay_study",
    "ask_batch",
    "build_settings",
    "failed_outcome",
    "run_trial",
    "trial_row",
    "best_row",
    "plain",
    "TUNE_SPAWN_KEY",
]

TUNE_SPAWN_KEY = 0x74756E65
"""First entry of the sampler seeds' spawn key ("tune"): disjoint from the episode streams."""
_REASON_CHARS = 200
"""A failed trial's reason is cut to this many characters (one line in the table)."""


def plain(value: Any) -> Any:
    """A numpy scalar as the Python value (what Optuna and TOML take)."""
    return value.item() if isinstance(value, np.generic) else value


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
    constant liar on), so ``study.ask`` gives what the next batch of the search would. A
    failed trial enters as ``FAIL`` (no value).
    """
    import optuna

    sampler = optuna.samplers.TPESampler(
        seed=_sampler_seed(seed, batch), n_startup_trials=startup, multivariate=True,
        constant_liar=True,
    )  # fmt: skip
    study = optuna.create_study(direction="maximize", sampler=sampler)
    distributions = space.distributions()
    for row in trials.to_dict("records"):
        params = {name: plain(row[name]) for name in distributions}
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


def ask_batch(
    space: SearchSpace, finished: Any, batch: int, size: int, seed: int, startup: int
) -> list[dict[str, Any]]:
    """The ``size`` trials of batch ``batch``, asked after the trials ``finished`` (earlier batches)."""
    with _quiet_optuna():
        study = replay_study(space, finished, seed=seed, batch=batch, startup=startup)
        distributions = space.distributions()
        return [
            {k: plain(v) for k, v in study.ask(distributions).params.items()} for _ in range(size)
        ]


# ------------------------------------------------------------------------------------ one trial


def _reason(err: BaseException) -> str:
    lines = str(err).strip().splitlines()
    text = f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__
    return text if len(text) <= _REASON_CHARS else text[: _REASON_CHARS - 1] + "…"


def failed_outcome(episodes: int, reason: str) -> dict[str, Any]:
    """The outcome of a trial that raised: every episode failed, with the reason."""
    return {
        "run_id": list(range(episodes)),
        "status": ["failed"] * episodes,
        "cumulative_reward": [float("nan")] * episodes,
        "error": reason,
    }


def build_settings(base: Any, params: dict[str, Any]) -> tuple[Any, str | None]:
    """``(settings, None)``, or ``(None, reason)`` when the trial's values make no valid config."""
    try:
        return apply_settings(base, params), None
    except Exception as err:  # noqa: BLE001 - a failed trial, not a failed study
        return None, _reason(err)


def run_trial(
    plant: PlantDefinition | Sequence[PlantDefinition],
    critic: Any,
    aae: Any,
    settings: Any,
    episodes: int,
    seed: int,
    steps: int | None,
) -> dict[str, Any]:
    """One trial: ``episodes`` validation episodes of HOFLON with ``settings`` (a worker task).

    ``plant`` may be several grade changes of one plant (``tune --transitions``): each runs
    ``episodes`` episodes, from the start grade's resting inputs as ``control`` does, and
    change c's episode e is run ``c·episodes + e`` of the outcome. An exception (not an
    interrupt) makes it a failed trial with the exception as its reason.
    """
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.jobs.control import at_rest
    from hoflon_cli.jobs.models import for_change

    changes = [plant] if isinstance(plant, PlantDefinition) else list(plant)
    outcome: dict[str, Any] = {"run_id": [], "status": [], "cumulative_reward": [], "error": None}
    try:
        for c, change in enumerate(changes):
            models = (for_change(critic, change), for_change(aae, change))  # per-target
            controller = HoflonController(change, *models, at_rest(change, settings))
            rollout = evaluate(
                change, controller, episodes, seed, n_steps=steps, purpose="validation"
            )
            table = rollout.episodes
            if "cumulative_reward" in table.columns:  # absent only when every episode failed
                rewards = table["cumulative_reward"].astype(float).tolist()
            else:
                rewards = [float("nan")] * len(table)
            outcome["run_id"] += (table["run_id"].astype(int) + c * episodes).tolist()
            outcome["status"] += table["status"].tolist()
            outcome["cumulative_reward"] += rewards
    except Exception as err:  # noqa: BLE001 - a failed trial, not a failed study
        return failed_outcome(episodes * len(changes), _reason(err))
    return outcome


def trial_row(
    number: int, batch: int, params: dict[str, Any], outcome: dict[str, Any]
) -> dict[str, Any]:
    """The trials-table row of a trial: its state, reward figures, reason of failure, values."""
    ok = [r for r, s in zip(outcome["cumulative_reward"], outcome["status"], strict=True)
          if s == "ok"]  # fmt: skip
    rewards = np.array(ok if ok else [np.nan])  # nan figures when every episode failed
    n_not_ok = len(outcome["status"]) - len(ok)
    error = outcome.get("error")
    row: dict[str, Any] = {
        "trial": number,
        "batch": batch,
        "state": "complete" if ok and not n_not_ok and error is None else "failed",
        "reward_mean": float(np.mean(rewards)),
        "reward_median": float(np.median(rewards)),
        "reward_min": float(np.min(rewards)),
        "reward_std": float(np.std(rewards)),
        "n_ok": len(ok),
        "n_not_ok": n_not_ok,
        "error": error,
    }
    row.update(params)
    return row


def best_row(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The complete trial with the highest mean reward (the earliest on a tie), or None."""
    complete = [r for r in rows if r["state"] == "complete"]
    if not complete:
        return None
    return max(complete, key=lambda r: (r["reward_mean"], -r["trial"]))

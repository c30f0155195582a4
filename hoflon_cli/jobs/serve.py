"""The live jobs: ``serve`` (HOFLON on a plant over OPC UA, every sample logged) and ``plant_server``.

``serve`` resolves the plant and its models as ``control`` does (the lineage rule of
:mod:`hoflon_cli.jobs.models`; models of another plant are refused in one line), reads and
checks the tag map, builds the controller and its supervisor — the far-off gate on φ_lat is the
AAE's training percentile, as shadow mode flags it, and the decision's time budget is the
smaller of the configured one and ``late_fraction`` of the sampling period — and runs the
service of :mod:`hoflon_cli.live.service`. Every sample goes to a ``session`` artifact staged in
chunks (:mod:`hoflon_cli.store.sessions`): a killed service loses at most the current chunk, and
the next ``serve`` of the plant first finalises what a killed one left.

``plant_server`` serves one simulator episode of a plant on OPC UA (:mod:`hoflon_cli.live.
virtual`) until it ends (and ``linger`` seconds more), with faults on request. It touches no
store.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.models import ModelChoice, load_critic_and_aae, resolve_models
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore, StagedArtifact, abandoned, stage

__all__ = ["ServeResult", "serve", "PlantServerResult", "plant_server", "finalise_session"]

_SESSION = "session"


@dataclass(frozen=True)
class ServeResult:
    """A finished (or stopped) service."""

    artifact: Artifact
    """The session artifact (every served sample)."""
    models: ModelChoice
    summary: dict[str, Any]
    recovered: list[str] = field(default_factory=list)
    """Sessions of killed services this start finalised."""


class _SessionLog:
    """The service's sink: samples buffered, written as a chunk every N samples or T seconds."""

    def __init__(self, staged: StagedArtifact, samples: int, seconds: float,
                 on_sample: Callable[[dict[str, Any]], None] | None) -> None:  # fmt: skip
        self.staged, self.samples, self.seconds, self.on_sample = (
            staged,
            samples,
            seconds,
            on_sample,
        )
        self.rows: list[dict[str, Any]] = []
        self.count = 0
        self._since = time.monotonic()

    def __call__(self, record: dict[str, Any]) -> None:
        self.rows.append(record)
        self.count += 1
        if self.on_sample is not None:
            self.on_sample(record)
        if len(self.rows) >= self.samples or time.monotonic() - self._since >= self.seconds:
            self.flush()

    def flush(self) -> None:
        if not self.rows:
            return
        import pandas as pd

        frame = pd.DataFrame(self.rows)
        self.staged.write_chunk(lambda path: frame.to_parquet(path, index=False), ".parquet")
        self.rows, self._since = [], time.monotonic()


def _percentiles(values: Any) -> dict[str, float] | None:
    import numpy as np

    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not len(values):
        return None
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}  # fmt: skip


def _summary(frame: Any) -> dict[str, Any]:
    """Counts and timings of a session's samples (the artifact's metrics)."""
    if not len(frame):
        return {"samples": 0}
    mode = frame["mode"].astype(str)
    lost = frame["reason"].astype(str) == "connection"
    shed = (mode == "fallback") & (mode.shift(fill_value="hoflon") == "hoflon")
    causes = frame.loc[shed, "last_reason"].astype(str).value_counts().to_dict()
    out: dict[str, Any] = {
        "samples": int(len(frame)),
        "served": int((~lost).sum()),
        "lost": int(lost.sum()),
        "fallback_samples": int((mode == "fallback").sum()),
        "hand_backs": int(shed.sum()),
        "hand_back_reasons": {str(k): int(v) for k, v in causes.items()},
        "returns": int(((mode == "hoflon") & (mode.shift() == "fallback")).sum()),
        "clamped": int(frame["clamped"].fillna(False).astype(bool).sum()),
        "mv_writes": int((frame["written"].fillna(False).astype(bool) & ~lost).sum()),
    }
    for column in ("sample_ms", "read_ms", "decide_ms", "write_ms"):
        if column in frame:
            out[column] = _percentiles(frame[column])
    return out


def finalise_session(staged: StagedArtifact, *, recovered: bool = False) -> Artifact | None:
    """Commit a staged session: its chunks as ``samples.parquet`` and a ``summary.json``.

    A session without a single complete chunk is discarded (None).
    """
    import pandas as pd

    chunks = staged.chunks()
    if not chunks:
        staged.discard()
        return None
    frame = pd.concat([pd.read_parquet(p) for p in chunks], ignore_index=True)
    summary = {**_summary(frame), "recovered": recovered}

    def fill(writer: Any, paths: list[Path]) -> None:
        frame.to_parquet(writer.path / "samples.parquet", index=False)
        (writer.path / "summary.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )

    return staged.finalise(fill, metrics=summary)


def _recover(store: ArtifactStore, plant_id: str) -> list[str]:
    out = []
    for staged in abandoned(store, _SESSION, plant_id):
        artifact = finalise_session(staged, recovered=True)
        if artifact is not None:
            out.append(artifact.id)
    return out


def _supervisor(plant: PlantDefinition, tags: Any, aae: Any, control: Any, period: float) -> Any:
    from hoflon_cli.control.supervisor import SafetySupervisor
    from hoflon_cli.evaluate.shadow import ShadowConfig, phi_threshold

    config = tags.supervisor
    budget = min(config.decision_budget_s, tags.late_fraction * period)
    config = replace(config, decision_budget_s=budget)
    threshold = None
    if config.phi_threshold is None:
        gate = ShadowConfig(threshold_percentile=config.phi_percentile)
        threshold, _ = phi_threshold(aae, control.phi_space, gate)
    return SafetySupervisor(plant, config, phi_threshold=threshold,
                            observation_bounds=tags.observation_bounds(plant))  # fmt: skip


def _run(coro: Any, stop: asyncio.Event) -> Any:
    """Run the service; SIGINT/SIGTERM ask it to stop after the current sample."""

    async def main() -> Any:
        loop = asyncio.get_running_loop()
        handled = []
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.add_signal_handler(sig, stop.set)
                    handled.append(sig)
        try:
            return await coro
        finally:
            for sig in handled:
                loop.remove_signal_handler(sig)

    return asyncio.run(main())


def serve(
    store: ArtifactStore,
    plant: PlantDefinition,
    *,
    endpoint: str,
    tags: Path | None = None,
    mode: str = "shadow",
    security: Any = None,
    artifact: str = "latest",
    critic: str | None = None,
    aae: str | None = None,
    solver: str | None = None,
    config_path: Path | None = None,
    profile: str | None = None,
    clock: float = 1.0,
    samples: int | None = None,
    chunk_samples: int = 20,
    chunk_seconds: float = 10.0,
    max_outage: float | None = None,
    on_sample: Callable[[dict[str, Any]], None] | None = None,
) -> ServeResult:
    """Serve HOFLON on a plant over OPC UA and commit the session.

    Raises:
        HoflonError: Bad options, a tag map that does not fit the plant, missing or mismatched
            models, a store that cannot take the session, an unreachable or refusing server, a
            node the server lacks (all before anything is written to the plant).
    """
    from hoflon_cli.config import config_to_dict
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.jobs.control import control_settings
    from hoflon_cli.live.opcua import ClientSecurity
    from hoflon_cli.live.service import LiveService, ServiceOptions
    from hoflon_cli.live.tagmap import load_tag_map, plant_tag_map

    spec = plant.spec
    if not clock > 0:
        raise HoflonError(f"--clock must be positive, got {clock}")
    if chunk_samples < 1 or not chunk_seconds > 0:
        raise HoflonError("--chunk-samples must be at least 1 and the chunk time positive")
    security = security if security is not None else ClientSecurity()
    period = spec.dt_seconds / clock
    options = ServiceOptions(mode=mode, period_s=period, samples=samples, max_outage_s=max_outage)
    tag_map = load_tag_map(tags, plant) if tags is not None else plant_tag_map(plant)
    security.check()
    settings = control_settings(plant, "hoflon", config_path=config_path, profile=profile,
                                solver=solver)  # fmt: skip
    store.check_writable(_SESSION, spec.id)
    recovered = _recover(store, spec.id)
    models = resolve_models(store, spec, "hoflon", artifact=artifact, critic=critic, aae=aae)
    q_model, manifold = load_critic_and_aae(plant, models)
    controller = HoflonController(plant, q_model, manifold, settings)
    supervisor = _supervisor(plant, tag_map, manifold, settings, period)
    run_config = {
        "plant": spec.id, "endpoint": endpoint, "mode": mode, "period_s": period,
        "clock": clock, "samples": samples, "tags": dict(tag_map.raw),
        "tags_source": tag_map.source, "supervisor": config_to_dict(supervisor.config),
        "phi_threshold": supervisor.phi_threshold, "control": config_to_dict(settings),
        "security": "none" if security.insecure else "Basic256Sha256/SignAndEncrypt",
    }  # fmt: skip
    parents = list(dict.fromkeys([models.critic.id, models.aae.id, models.dataset.id]))
    staged = stage(store, _SESSION, spec.id, config=run_config, seed=0, parents=parents,
                   extra={"artifacts": models.ids(), "endpoint": endpoint, "mode": mode})  # fmt: skip
    log = _SessionLog(staged, chunk_samples, chunk_seconds, on_sample)
    stop = asyncio.Event()
    service = LiveService(plant, tag_map, controller, supervisor, endpoint, security, options,
                          log, stop)  # fmt: skip
    failure: HoflonError | None = None
    try:
        counts = _run(service.run(), stop)
    except HoflonError as err:
        if log.count == 0:  # refused at the start: nothing served, nothing to keep
            staged.discard()
            raise
        failure, counts = err, {"served": service.served, "outages": service.outages}
    except BaseException:
        log.flush()  # keep what was served; the next start finalises it
        staged.release()
        raise
    log.flush()
    art = finalise_session(staged)
    if art is None:
        raise HoflonError("the service stopped before serving a sample; nothing was stored")
    if failure is not None:
        raise HoflonError(f"{failure} (the session so far is {art.id})")
    summary = {**art.metrics, **counts}
    return ServeResult(art, models, summary, recovered)


@dataclass(frozen=True)
class PlantServerResult:
    """A virtual plant's episode."""

    endpoint: str
    steps: int
    cumulative_reward: float
    mv_writes: int
    violations: list[str]


def plant_server(
    plant: PlantDefinition,
    *,
    seed: int = 0,
    episode: int = 0,
    purpose: str = "evaluation",
    steps: int | None = None,
    clock: float | None = None,
    port: int = 4840,
    tags: Path | None = None,
    security: Any = None,
    faults: Sequence[str] = (),
    linger: float = 5.0,
    on_ready: Callable[[str], None] | None = None,
) -> PlantServerResult:
    """Serve episode ``episode`` of ``seed`` on OPC UA until it ends (and ``linger`` s more).

    Raises:
        HoflonError: A plant without a simulator, a bad tag map, fault or option, a port in use.
    """
    from hoflon_cli.live.faults import parse_fault
    from hoflon_cli.live.tagmap import load_tag_map, plant_tag_map
    from hoflon_cli.live.virtual import ServerSecurity, VirtualPlant

    if episode < 0 or (steps is not None and steps < 1) or linger < 0:
        raise HoflonError("--episode must be >= 0, --steps >= 1 and --linger >= 0")
    tag_map = load_tag_map(tags, plant) if tags is not None else plant_tag_map(plant)
    scheduled = [parse_fault(text, plant.spec.observation_names) for text in faults]
    virtual = VirtualPlant(plant, tag_map, seed=seed, episode=episode, purpose=purpose,
                           n_steps=steps, clock=clock, security=security or ServerSecurity(),
                           port=port, faults=scheduled)  # fmt: skip
    stop = asyncio.Event()

    async def main() -> None:
        endpoint = await virtual.start()
        try:
            if on_ready is not None:
                on_ready(endpoint)
            running = asyncio.ensure_future(virtual.run())
            stopped = asyncio.ensure_future(stop.wait())
            await asyncio.wait({running, stopped}, return_when=asyncio.FIRST_COMPLETED)
            if running.done() and not stop.is_set():
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=linger)
            running.cancel()
            stopped.cancel()
        finally:
            await virtual.stop()

    _run(main(), stop)
    rewards = virtual.trajectory()["rewards"]
    return PlantServerResult(virtual.endpoint, virtual.k, float(rewards.sum()),
                             len(virtual.writes), list(virtual.violations))  # fmt: skip

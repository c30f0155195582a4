"""``hoflon serve`` and ``hoflon plant-server``: HOFLON on a plant over OPC UA, and a plant to try it on.

``serve`` runs HOFLON behind its safety supervisor against an OPC UA server (shadow mode first:
recommendations only; then control), logging every sample to a ``session`` artifact.
``plant-server`` serves a simulator episode on OPC UA on localhost, with faults on request.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli import options
from hoflon_cli.cli.common import (
    emit,
    err_console,
    interactive,
    key_value_table,
    open_store,
    resolve_plant,
)

__all__ = ["serve", "plant_server"]

ENDPOINT = typer.Option(
    ..., "--endpoint", "-e", help="The plant's server: opc.tcp://HOST:PORT/PATH."
)
TAGS = typer.Option(
    None, "--tags", help="Tag map .toml \\[default: the plant's own (shipped, or its \\[opcua])]."
)
MODE = typer.Option(
    "shadow", "--mode", help="shadow: publish recommendations, write no MV; control: write them."
)
CLOCK = typer.Option(
    1.0, "--clock", help="Real-time factor: the sampling period is the plant's dt / FACTOR."
)
SAMPLES = typer.Option(None, "--samples", help="Stop after this many samples \\[default: run on].")
INSECURE = typer.Option(
    False, "--insecure", help="No security at all (localhost demos only; never on a plant)."
)
CERT = typer.Option(None, "--cert", help="This side's certificate (PEM or DER).")
KEY = typer.Option(None, "--key", help="This side's private key (PEM or DER).")
SERVER_CERT = typer.Option(None, "--server-cert", help="The server's certificate (PEM or DER).")
USER = typer.Option(None, "--user", help="User name, when the server asks for one.")
PASSWORD = typer.Option(
    None, "--password", envvar="HOFLON_OPCUA_PASSWORD", help="Password (or $HOFLON_OPCUA_PASSWORD)."
)
CHUNK = typer.Option(20, "--chunk-samples", help="Samples per chunk of the session log.")
OUTAGE = typer.Option(
    None, "--max-outage", help="Give up after this many seconds without a connection."
)


def serve(
    ctx: typer.Context,
    plant: str = options.PLANT,
    endpoint: str = ENDPOINT,
    tags: Path = TAGS,
    mode: str = MODE,
    artifact: str = options.ARTIFACT,
    critic: str = options.CRITIC,
    aae: str = options.AAE,
    solver: str = options.SOLVER,
    config: Path = options.CONFIG,
    profile: str = options.PROFILE,
    clock: float = CLOCK,
    samples: int = SAMPLES,
    insecure: bool = INSECURE,
    cert: Path = CERT,
    key: Path = KEY,
    server_cert: Path = SERVER_CERT,
    user: str = USER,
    password: str = PASSWORD,
    chunk_samples: int = CHUNK,
    max_outage: float = OUTAGE,
) -> None:
    """Run HOFLON behind its safety supervisor on a plant's OPC UA server; log every sample.

    Example: hoflon serve --plant poly --endpoint opc.tcp://127.0.0.1:4840/hoflon/poly --insecure
    """
    from hoflon_cli.jobs.serve import serve as run
    from hoflon_cli.live.opcua import ClientSecurity

    definition = resolve_plant(ctx, plant)
    security = ClientSecurity(insecure, cert, key, server_cert, user, password)
    result = run(
        open_store(ctx), definition, endpoint=endpoint, tags=tags, mode=mode, security=security,
        artifact=artifact, critic=critic, aae=aae, solver=solver, config_path=config,
        profile=profile, clock=clock, samples=samples, chunk_samples=chunk_samples,
        max_outage=max_outage, on_sample=_sample_line(definition) if interactive() else None,
    )  # fmt: skip
    emit(ctx, _serve_data(result), lambda: _render_serve(result))


def _serve_data(result: Any) -> dict[str, Any]:
    art = result.artifact
    return {
        "artifact": art.id,
        "path": str(art.path),
        "artifacts": result.models.ids(),
        "recovered": result.recovered,
        "summary": result.summary,
    }


def _sample_line(definition: Any) -> Any:
    names = definition.spec.action_names

    def show(record: dict[str, Any]) -> None:
        moves = "  ".join(f"{n}={record.get(n + '_phys', float('nan')):.4g}" for n in names)
        why = f"  ({record['detail']})" if record.get("detail") else ""
        err_console.print(
            f"sample {record['sample']:>5}  {record['mode']:<8} {moves}  "
            f"φ={record.get('phi_lat', float('nan')):.3g}  "
            f"{record.get('sample_ms', float('nan')):.1f} ms{why}",
            markup=False,
        )

    return show


def _render_serve(result: Any) -> None:
    s = result.summary
    reasons = ", ".join(f"{k} {v}" for k, v in s.get("hand_back_reasons", {}).items()) or "none"
    timing = s.get("sample_ms") or {}
    rows = [
        ("session", result.artifact.id),
        ("samples (served / lost)", f"{s.get('samples', 0)} ({s.get('served', 0)} / {s.get('lost', 0)})"),
        ("samples in fallback", str(s.get("fallback_samples", 0))),
        ("hand-backs (reasons)", f"{s.get('hand_backs', 0)} ({reasons})"),
        ("MV writes", str(s.get("mv_writes", 0))),
        ("read → decide → write p50 / p99",
         f"{timing.get('p50', float('nan')):.1f} / {timing.get('p99', float('nan')):.1f} ms"),
    ]  # fmt: skip
    if result.recovered:
        rows.append(("finalised from a killed service", ", ".join(result.recovered)))
    key_value_table("hoflon serve", rows)
    err_console.print(f"stored in {result.artifact.path}")


SEED = typer.Option(0, "--seed", help="Evaluation root seed (the episodes of hoflon control).")
EPISODE = typer.Option(0, "--episode", help="Which evaluation episode of the seed.")
STEPS = typer.Option(None, "--steps", help="Episode length \\[default: the plant's horizon].")
PLANT_CLOCK = typer.Option(
    None,
    "--clock",
    help="Step every dt / FACTOR seconds \\[default: when the service has written].",
)
PORT = typer.Option(4840, "--port", help="Port on 127.0.0.1.")
TRUST = typer.Option(None, "--trust", help="A trusted client certificate or a folder of them.")
FAULT = typer.Option(
    None, "--fault", help="Inject a fault, e.g. nan:T@20+3, bad:P@30, drop@40, slow:0.5@50+2 "
    "(repeatable; also writable at run time into <plant>.faults.command).",
)  # fmt: skip
LINGER = typer.Option(5.0, "--linger", help="Seconds to keep serving after the episode ends.")


def plant_server(
    ctx: typer.Context,
    plant: str = options.PLANT,
    seed: int = SEED,
    episode: int = EPISODE,
    steps: int = STEPS,
    clock: float = PLANT_CLOCK,
    port: int = PORT,
    tags: Path = TAGS,
    insecure: bool = INSECURE,
    cert: Path = CERT,
    key: Path = KEY,
    trust: list[Path] = TRUST,
    user: str = USER,
    password: str = PASSWORD,
    fault: list[str] = FAULT,
    linger: float = LINGER,
) -> None:
    """Serve a simulator episode on OPC UA on 127.0.0.1, with faults on request (a virtual plant).

    Example: hoflon plant-server --plant poly --seed 0 --clock 600 --insecure
    """
    from hoflon_cli.jobs.serve import plant_server as run
    from hoflon_cli.live.virtual import ServerSecurity

    definition = resolve_plant(ctx, plant)
    security = ServerSecurity(insecure, cert, key, tuple(trust or ()), user, password)
    result = run(
        definition, seed=seed, episode=episode, steps=steps, clock=clock, port=port, tags=tags,
        security=security, faults=fault or (), linger=linger,
        on_ready=lambda url: err_console.print(f"serving {definition.id} at {url}", markup=False),
    )  # fmt: skip
    data = {"endpoint": result.endpoint, "steps": result.steps,
            "cumulative_reward": result.cumulative_reward, "mv_writes": result.mv_writes,
            "violations": result.violations}  # fmt: skip
    rows = [(k.replace("_", " "), str(v)) for k, v in data.items() if k != "violations"]
    rows.append(("writes outside the bounds", str(len(result.violations))))
    emit(ctx, data, lambda: key_value_table(f"{definition.id}: virtual plant", rows))

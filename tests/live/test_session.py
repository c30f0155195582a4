"""Kill ``hoflon serve`` mid-session: its session is valid and complete up to the last chunk.

The service runs as a real process (the console entry point) against the virtual plant; once
it has written a few chunks it is killed with SIGKILL. The next ``serve`` of the plant finalises
what the killed one left before it starts its own session.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hoflon_cli.jobs.serve import serve
from hoflon_cli.jobs.store import open_store
from hoflon_cli.live.opcua import ClientSecurity
from hoflon_cli.plants import POLY
from hoflon_cli.store import ArtifactStore

CHUNK = 3


def _chunks(store: Path) -> list[Path]:
    return sorted(store.glob(".sessions/session.*/chunks/0*"))


def test_a_killed_service_loses_at_most_its_current_chunk(store, tag_file, plants) -> None:
    handle = plants(POLY)
    handle.restart(seed=0, episode=2, n_steps=200)
    tags = tag_file("poly")
    command = [
        sys.executable, "-m", "hoflon_cli.cli.main", "--store", str(store), "serve",
        "--plant", "poly", "--endpoint", handle.endpoint, "--tags", str(tags),
        "--mode", "control", "--insecure", "--profile", "small", "--clock", "1800",
        "--chunk-samples", str(CHUNK),
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               env={**os.environ, "CI": "1"})  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while len(_chunks(store)) < 3 and time.monotonic() < deadline:
            assert process.poll() is None, process.stderr.read().decode()
            time.sleep(0.05)
        process.send_signal(signal.SIGKILL)
        process.wait(10)
    finally:
        if process.poll() is None:
            process.kill()
    written = len(_chunks(store))
    assert written >= 3
    assert ArtifactStore(store).list(kind="session") == []  # nothing committed by the killed one
    served_before_kill = handle.plant.k

    handle.restart(seed=0, episode=0, n_steps=2)
    result = serve(open_store(store), POLY, endpoint=handle.endpoint, tags=tags, mode="control",
                   security=ClientSecurity(insecure=True), profile="small", clock=1800,
                   samples=2)  # fmt: skip
    (recovered,) = result.recovered
    artifact = ArtifactStore(store).resolve(recovered)
    frame = pd.read_parquet(artifact.path / "samples.parquet")
    assert len(frame) == written * CHUNK  # every complete chunk, nothing of the torn one
    assert np.array_equal(frame["sample"].to_numpy(), np.arange(len(frame)))
    assert len(frame) <= served_before_kill + 1 and artifact.metrics["recovered"] is True
    assert artifact.manifest["config"]["mode"] == "control" and artifact.parents
    assert all(r.ok for r in ArtifactStore(store).verify())
    assert list(store.glob(".sessions/*")) == []
    assert result.artifact.id != recovered and result.summary["served"] == 2

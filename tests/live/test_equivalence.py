"""Same controller: ``serve`` against the virtual plant gives the episodes of ``hoflon control``.

The virtual plant serves evaluation episode i of seed 0 in physical units; the service reads it,
decides with ``HoflonController.propose``, supervises and writes back. When nothing faults
(no far-off gate, no move limit) the actions and rewards are those of the rollout
``hoflon control`` commits for the same seed, to float precision, on both plants.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.jobs.control import control
from hoflon_cli.jobs.serve import serve
from hoflon_cli.jobs.store import open_store
from hoflon_cli.live.opcua import ClientSecurity
from hoflon_cli.plants import PAPER, POLY

STEPS = 6


@pytest.mark.parametrize("plant", [POLY, PAPER], ids=["poly", "paper"])
def test_serve_gives_the_episodes_of_control(plant, store, tag_file, plants) -> None:
    root = open_store(store)
    rollout = control(root, plant, "hoflon", episodes=2, seed=0, steps=STEPS, profile="small")
    frame = pd.read_parquet(rollout.artifact.path / "steps.parquet")
    path = tag_file(plant.short, limits=False)
    names = list(plant.spec.action_names)
    handle = plants(plant)
    for episode in (0, 1):
        handle.restart(seed=0, episode=episode, n_steps=STEPS)
        result = serve(root, plant, endpoint=handle.endpoint, tags=path, mode="control",
                       security=ClientSecurity(insecure=True), profile="small",
                       samples=STEPS)  # fmt: skip
        assert handle.wait_done(10)
        episode_log = handle.plant.trajectory()
        violations = handle.plant.violations
        expected = frame[frame["run_id"] == episode]
        np.testing.assert_allclose(episode_log["actions"], expected[names].to_numpy(), rtol=1e-12,
                                   atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(episode_log["rewards"], expected["reward"].to_numpy(),
                                   rtol=1e-9, atol=1e-9)  # fmt: skip
        samples = pd.read_parquet(result.artifact.path / "samples.parquet")
        assert (samples["mode"] == "hoflon").all() and (samples["reason"] == "").all()
        np.testing.assert_allclose(samples[names].to_numpy(), expected[names].to_numpy(),
                                   rtol=1e-12, atol=1e-12)  # fmt: skip
        assert violations == [] and result.summary["mv_writes"] == STEPS


def test_the_serve_command_reports_its_session(cli, store, tag_file, plants) -> None:
    handle = plants(POLY)
    handle.restart(seed=0, episode=3, n_steps=3)
    result = cli(store, "serve", "--plant", "poly", "--endpoint", handle.endpoint, "--tags",
                 str(tag_file("poly")), "--mode", "control", "--insecure", "--profile", "small",
                 "--clock", "1800", "--samples", "3", json=True)  # fmt: skip
    data = cli.json_out(result)
    assert data["artifact"] == "polymerization-cstr/session/v1" and data["recovered"] == []
    assert data["summary"]["served"] == 3 and data["summary"]["mv_writes"] == 3
    assert set(data["artifacts"]) == {"critic", "aae", "dataset"}

"""Bad input to ``hoflon serve`` / ``plant-server``: one line naming the problem, a non-zero exit,
nothing written to the plant and nothing left in the store."""

from __future__ import annotations

import copy

import pytest

from hoflon_cli.live.virtual import free_port
from hoflon_cli.plants import POLY
from hoflon_cli.store import ArtifactStore

from .conftest import test_tags


def _map(change):
    data = copy.deepcopy(test_tags("poly"))
    change(data)
    return data


CASES = {
    "unknown-signal": (
        lambda d: d["signals"].update(Q={"node": "ns=2;s=poly.Q", "unit": "K"}),
        [], "unknown signal 'Q' in [signals]",
    ),
    "node-missing": (
        lambda d: d["signals"]["T"].update(node="ns=2;s=poly.T_typo"),
        [], "node ns=2;s=poly.T_typo (signal T) is not on the server",
    ),
    "status-node-missing": (
        lambda d: d["status"].update(q_hat="ns=2;s=poly.hoflon.qhat"),
        [], "node ns=2;s=poly.hoflon.qhat (status q_hat) is not on the server",
    ),
    "unit-contradicts": (
        lambda d: d["signals"]["T"].update(unit="degC"),
        [], "'degC' contradicts the plant's unit of T, 'K'",
    ),
    "models-of-another-plant": (
        lambda d: None,
        ["--critic", "paper-machine/critic/v1"], "is an artifact of paper-machine",
    ),
    "unreachable": (lambda d: None, ["--endpoint", "unreachable"], "cannot reach"),
    "not-an-endpoint": (lambda d: None, ["--endpoint", "http://x"], "not an opc.tcp://"),
    "bad-mode": (lambda d: None, ["--mode", "auto"], "--mode must be shadow or control"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_and_writes_nothing(case, cli, store, tag_file, plants) -> None:
    change, extra, message = CASES[case]
    handle = plants(POLY)
    handle.restart(seed=0, episode=0, n_steps=3)
    endpoint = handle.endpoint
    if "unreachable" in extra:
        endpoint = f"opc.tcp://127.0.0.1:{free_port()}/nobody"
        extra = []
    elif "--endpoint" in extra:
        endpoint, extra = extra[1], []
    path = tag_file("poly", _map(change))
    result = cli(store, "serve", "--plant", "poly", "--endpoint", endpoint, "--tags", str(path),
                 "--mode", "control", "--insecure", "--profile", "small", "--samples", "2",
                 *extra, ok=False)  # fmt: skip
    assert result.exit_code != 0
    [line] = result.stderr.strip().splitlines()
    assert line.startswith("error:") and message in line, line
    assert handle.plant.writes == [] and handle.plant.k == 0
    assert ArtifactStore(store).list(kind="session") == [] and list(store.glob(".sessions/*")) == []


def test_plant_server_bad_input(cli, tmp_path) -> None:
    for args, message in (
        (["--plant", "poly", "--fault", "melt@3"], "unknown kind 'melt'"),
        (["--plant", "poly"], "needs --cert and --key"),
        (["--plant", "poly", "--insecure", "--clock", "0"], "--clock must be positive"),
    ):
        result = cli(tmp_path, "plant-server", *args, ok=False)
        assert result.exit_code != 0
        [line] = result.stderr.strip().splitlines()
        assert message in line, line

"""The tag map: the shipped ones fit their plants; every mistake is one line naming it."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hoflon_cli.live import LiveError
from hoflon_cli.live.faults import parse_fault
from hoflon_cli.live.tagmap import parse_tag_map, plant_tag_map
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.description import parse_description

from .conftest import shipped


@pytest.mark.parametrize("plant", [POLY, PAPER], ids=["poly", "paper"])
def test_the_shipped_maps_fit_their_plants(plant) -> None:
    tags = plant_tag_map(plant)
    spec = plant.spec
    assert [t.signal for t in tags.measurements] == list(spec.observation_names)
    assert [t.signal for t in tags.actions] == list(spec.action_names)
    assert all(t.unit == s.unit for t, s in zip(tags.actions, spec.actions, strict=True))
    low, high = tags.observation_bounds(plant)
    assert np.all(low < high)
    assert tags.trigger_kind == "counter" and set(tags.status) >= {"mode", "heartbeat", "reason"}
    assert len(tags.nodes()) == len(set(tags.nodes()))


def _broken(change) -> dict:
    data = copy.deepcopy(shipped("poly"))
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["signals"].update(Q={"node": "ns=2;s=q", "unit": "K"}), "unknown signal 'Q'"),
        (lambda d: d["signals"].pop("T"), "no tag for the plant's signal 'T'"),
        (lambda d: d["signals"]["T"].update(unit="degC"), "'degC' contradicts the plant's unit"),
        (lambda d: d["signals"]["u_I"].update(low=0.0), "an MV's bounds are the plant's"),
        (lambda d: d["signals"]["P"].pop("high"), "'high' in [signals.P] is required"),
        (lambda d: d["signals"]["P"].update(node="poly.P"), "is not an OPC UA node id"),
        (lambda d: d["trigger"].update(kind="edge"), "must be one of counter"),
        (lambda d: d["supervisor"].update(clean=3), "unknown key 'clean' in [supervisor]"),
        (lambda d: d["supervisor"].update(move_limit=[0.1, 0.1]), "give each MV its move_limit"),
        (lambda d: d["tags"].update(plant="paper-machine"), "is for plant 'paper-machine'"),
        (lambda d: d.update(extra={}), "unknown table 'extra'"),
    ],
)
def test_a_bad_tag_map_is_one_line(change, message) -> None:
    with pytest.raises(LiveError) as caught:
        parse_tag_map(_broken(change), POLY, source="my-tags.toml")
    text = str(caught.value)
    assert message in text and "my-tags.toml" in text and "\n" not in text


def test_move_limits_are_physical_and_become_scaled() -> None:
    data = _broken(lambda d: d["signals"]["u_Tc"].update(move_limit=12.0))
    tags = parse_tag_map(data, POLY)
    assert np.allclose(tags.supervisor.move_limit, [1.0, 0.1])  # u_I: its whole range


def test_a_plant_description_carries_its_tag_map() -> None:
    from pathlib import Path

    from hoflon_cli.config import read_toml

    root = Path(__file__).resolve().parents[2]
    data = read_toml(root / "examples" / "historian_plant.toml")
    table = shipped("poly")
    table.pop("tags")
    data["opcua"] = table
    plant = parse_description(data, source="r101.toml").definition()
    tags = plant_tag_map(plant)
    assert tags.plant == "r101-reactor" and tags.source.startswith("[opcua]")
    assert [t.signal for t in tags.actions] == ["u_I", "u_Tc"]
    stored = parse_description(parse_description(data).to_dict()).definition()
    assert plant_tag_map(stored).trigger == tags.trigger  # kept through import-data's manifest


def test_the_fault_grammar() -> None:
    names = POLY.spec.observation_names
    fault = parse_fault("nan:T@20+3", names)
    assert (fault.kind, fault.signal, fault.start, fault.steps) == ("nan", "T", 20, 3)
    assert fault.active(22) and not fault.active(23)
    assert parse_fault("slow:0.25@5", names).seconds == 0.25
    assert parse_fault("kill", names, next_step=7).start == 7
    for bad, why in (("nan:Q@2", "name a measured signal"), ("melt@2", "unknown kind"),
                     ("drop:x", "takes no argument"), ("nan T", "expected KIND")):  # fmt: skip
        with pytest.raises(LiveError, match=why):
            parse_fault(bad, names)

"""Faults on a real OPC UA server: the fallback takes over within one sample, bumplessly and back.

Each case serves the poly plant in control mode, with move limits, and injects one fault of
the virtual plant at step 3. The judgement, for every fault kind:

* the sample at which the fault shows is already in the fallback, and the session artifact
  records why (its ``reason`` and a ``detail`` naming the tag or the connection);
* every MV the plant received lies inside the action box and within the move limit of the value
  in place before it (so the hand-back and the return are bumpless), and the plant saw nothing
  out of bounds;
* after the fault clears and ``clean_samples`` clean samples pass, HOFLON is back in command.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.jobs.serve import serve
from hoflon_cli.jobs.store import open_store
from hoflon_cli.live.faults import parse_fault
from hoflon_cli.live.opcua import ClientSecurity
from hoflon_cli.plants import PAPER, POLY

from .conftest import MOVE_LIMITS

STEPS = 10
ONSET = 3

CASES = [
    ("nan:T@3+2", "nan", "T is not a number"),
    ("bad:P@3+2", "bad-status", "P: BadSensorFailure"),
    ("oob:T@3+2", "out-of-bounds", "outside [250, 450]"),
    ("stale:M@3+2", "stale", "M: source timestamp"),
    ("frozen:T@3+2", "stale", "T unchanged"),
    ("heartbeat@3+2", "heartbeat", "heartbeat stopped"),
    ("disable@3+2", "disabled", "disabled by the operator"),
    ("drop@3", "connection", "connection lost"),
    ("kill:0.6@3", "connection", ""),
    ("slow:0.45@3+2", "late", "late:"),
]


def _serve(plant, store, tag_file, handle, faults, mode="control", steps=STEPS):
    names = plant.spec.observation_names
    handle.restart(seed=0, episode=0, n_steps=steps,
                   faults=[parse_fault(f, names) for f in faults])  # fmt: skip
    result = serve(open_store(store), plant, endpoint=handle.endpoint, tags=tag_file(plant.short),
                   mode=mode, security=ClientSecurity(insecure=True), profile="small",
                   clock=plant.spec.dt_seconds, samples=steps)  # fmt: skip
    handle.wait_done(10)
    return result, pd.read_parquet(result.artifact.path / "samples.parquet")


def check_writes(plant, virtual) -> None:
    """Every MV write inside the box and within the move limit of the value before it."""
    spec = plant.spec
    assert virtual.violations == []
    for j, signal in enumerate(spec.actions):
        before = float(signal.to_physical(virtual.initial[j]))
        limit = MOVE_LIMITS[signal.name]
        for _, _, value in (w for w in virtual.writes if w[1] == signal.name):
            assert signal.physical_low - 1e-9 <= value <= signal.physical_high + 1e-9
            assert abs(value - before) <= limit * (1 + 1e-9), (signal.name, before, value)
            before = value


@pytest.mark.parametrize(("fault", "reason", "detail"), CASES, ids=[c[0] for c in CASES])
def test_each_fault_ends_in_the_fallback_within_one_sample(
    fault, reason, detail, store, tag_file, plants
) -> None:
    handle = plants(POLY)
    result, frame = _serve(POLY, store, tag_file, handle, [fault])
    triggers = frame["trigger"].to_numpy(dtype=float)
    before = np.flatnonzero(triggers == ONSET - 1)[-1]
    assert (frame["mode"].iloc[: before + 1] == "hoflon").all()  # clean before the fault
    after = frame.iloc[before + 1 :].reset_index(drop=True)
    errors = after["write_error"].fillna("").astype(str)
    shows = np.flatnonzero((after["reason"] != "") | (errors != ""))[0]
    if errors[shows].startswith("connection lost"):
        # that sample's write went down with the connection (it never reached the plant, or
        # its answer was lost): the fallback must be in command from the very next record on
        assert after["mode"][shows] == "hoflon"
        shows += 1
    onset = after.iloc[shows]
    assert onset["mode"] == "fallback" and onset["reason"] == reason, onset.to_dict()
    if ":" in fault and fault.split(":")[0] in ("nan", "bad", "oob", "stale", "frozen"):
        assert onset["trigger"] == ONSET  # a measurement fault shows in its own sample
    assert detail in str(onset["detail"]) or detail in str(onset.get("write_error", ""))
    assert onset["last_reason"] == reason
    check_writes(POLY, handle.plant)
    assert frame["mode"].iloc[-1] == "hoflon", "HOFLON did not take the loops back"
    summary = result.summary
    assert summary["hand_backs"] >= 1 and summary["hand_back_reasons"].get(reason, 0) >= 1
    assert summary["returns"] >= 1


def test_shadow_writes_no_mv_and_control_starts_bumpless(store, tag_file, plants) -> None:
    handle = plants(PAPER)
    result, frame = _serve(PAPER, store, tag_file, handle, ["nan:Y2@2"], mode="shadow", steps=5)
    virtual = handle.plant
    assert virtual.writes == [] and result.summary["mv_writes"] == 0
    assert not frame["written"].any() and (frame["service_mode"] == "shadow").all()
    assert frame.loc[frame["trigger"] == 2, "reason"].iloc[0] == "nan"
    # the recommendations were published, where the tag map says
    recommended = virtual.server.read_attribute_value(
        virtual._nodes["ns=2;s=paper.U1.recommendation"].id
    ).Value.Value
    assert recommended == pytest.approx(frame["U1_phys"].iloc[-1])
    result, frame = _serve(PAPER, store, tag_file, handle, [], mode="control", steps=4)
    check_writes(PAPER, handle.plant)  # the first move within the limit of the value in place
    assert len(handle.plant.writes) == 4 * PAPER.spec.n_actions


def test_a_fault_written_into_the_command_node_acts(store, tag_file, plants) -> None:
    """A person triggers faults through the plant's faults.command node (here: the test)."""
    import asyncio

    from asyncua import Client

    handle = plants(POLY)
    handle.restart(seed=0, episode=1, n_steps=3)

    async def command() -> None:
        async with Client(handle.endpoint) as client:
            await client.get_node("ns=2;s=poly.faults.command").write_value("bad:T@1")

    asyncio.run(command())
    assert [str(f) for f in handle.plant.faults] == ["bad:T@1+1"]


def test_on_a_clock_a_late_or_skipped_sample_is_a_fault(store, tag_file, plants) -> None:
    """A plant on its own clock does not wait: an answer held past the period is a late
    decision, and the sample it made the service skip is one too, never a silent skip."""
    handle = plants(POLY)
    clock = POLY.spec.dt_seconds / 0.25  # a sample every 0.25 s
    handle.restart(seed=0, episode=0, n_steps=16, clock=clock,
                   faults=[parse_fault("slow:0.6@3", POLY.spec.observation_names)])  # fmt: skip
    result = serve(open_store(store), POLY, endpoint=handle.endpoint, tags=tag_file("poly"),
                   mode="control", security=ClientSecurity(insecure=True), profile="small",
                   clock=clock, samples=13)  # fmt: skip
    frame = pd.read_parquet(result.artifact.path / "samples.parquet")
    at = frame[frame["trigger"] == 3].iloc[0]
    assert at["mode"] == "fallback" and at["reason"] == "late" and "late:" in at["detail"]
    assert frame["detail"].str.contains("missed").any()  # the sample the delay made it skip
    check_writes(POLY, handle.plant)
    assert frame["mode"].iloc[-1] == "hoflon"

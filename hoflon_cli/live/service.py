"""The service loop of ``hoflon serve``: trigger → read → decide → supervise → write, every sample.

One served sample:

1. **wait** for the plant's trigger to change (its node is part of the one batched read, polled
   until it moves; with ``kind = "clock"`` the service's own clock ticks instead). The first
   sample is the state the plant is in when the service starts.
2. **read**, in one request: every measurement with its status and source timestamp, the value
   in place of every MV, the trigger, the plant's heartbeat and the operator's enable. Values are
   converted to the plant's scaled units. A Bad measurement keeps its last good value (flagged
   Bad); its age is counted in samples since its source timestamp last moved, and with
   ``frozen_after`` a value that does not change at all counts as stale.
3. **commit** the previous step with the MVs that were really in place during it (so HOFLON's
   integrators and a_{k−1} follow the plant, in shadow mode as in control), then **decide**: one
   call of :meth:`HoflonController.propose` — the decision function of ``hoflon control``.
4. **supervise**: :meth:`SafetySupervisor.step` with the plant's health (Bad status, ages,
   heartbeat, enable, the time since the trigger, a decision that raised), which clamps and may
   hand the loops to the fallback.
5. **write**, in one request: in control mode the MVs (physical units; checked finite and
   inside the action box once more), then the recommendations and the status tags, the
   service's heartbeat last (a plant may step on it).

A sample decided later than ``late_fraction`` of the period after its trigger, or one that
skipped a trigger value, is late: a fault, not a silent skip. A lost connection hands the loops
to the fallback at once (reason ``connection``), the service reconnects, and after
``clean_samples`` clean samples HOFLON returns, its first move within the move limit of the
value in place. Every sample — served or lost — goes to the sink as one flat record.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.live import LiveError
from hoflon_cli.live.opcua import ClientSecurity, Reading, Wire, WireError, connect, one_line

if TYPE_CHECKING:
    from hoflon_cli.control.supervisor import SafetySupervisor
    from hoflon_cli.live.tagmap import TagMap
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = ["ServiceOptions", "LiveService", "MODES"]

MODES = ("shadow", "control")
"""``shadow``: publish recommendations, write no MV; ``control``: write the MVs."""

Sink = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class ServiceOptions:
    """How the service runs."""

    mode: str = "shadow"
    """One of :data:`MODES`."""
    period_s: float = 1.0
    """The sampling period on the wall clock (the plant's ``dt_seconds`` / the clock factor)."""
    samples: int | None = None
    """Stop after this many served samples (None: until stopped)."""
    poll_s: float | None = None
    """Trigger polling interval (default: a fiftieth of the period, at most 20 ms)."""
    timeout_s: float = 4.0
    """Request timeout."""
    max_outage_s: float | None = None
    """Give up after this long without a connection (None: keep trying)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise LiveError(f"--mode must be shadow or control, got {self.mode!r}")
        if not self.period_s > 0:
            raise LiveError(f"the sampling period must be positive, got {self.period_s}")
        if self.samples is not None and self.samples < 1:
            raise LiveError(f"--samples must be at least 1, got {self.samples}")


class LiveService:
    """HOFLON behind its supervisor on an OPC UA plant (module docstring).

    Args:
        plant: The plant's definition.
        tags: Its checked tag map.
        controller: A :class:`~hoflon_cli.control.controller.HoflonController` of the plant.
        supervisor: The :class:`~hoflon_cli.control.supervisor.SafetySupervisor` (n = 1).
        endpoint: ``opc.tcp://HOST:PORT/PATH``.
        security: How to authenticate.
        options: Mode, period, how long to run.
        sink: Called with every sample's record (a flat dict).
        stop: Set it to stop after the current sample.
    """

    def __init__(
        self,
        plant: PlantDefinition,
        tags: TagMap,
        controller: Any,
        supervisor: SafetySupervisor,
        endpoint: str,
        security: ClientSecurity,
        options: ServiceOptions,
        sink: Sink,
        stop: asyncio.Event | None = None,
    ) -> None:
        self.plant, self.spec, self.tags = plant, plant.spec, tags
        self.controller, self.supervisor = controller, supervisor
        self.endpoint, self.security, self.options, self.sink = endpoint, security, options, sink
        self.stop = stop
        self.period = options.period_s
        self.poll = options.poll_s or min(self.period / 50, 0.02)
        self.wire: Wire | None = None
        n_obs = self.spec.n_observations
        self._reads = [t.read_node for t in tags.measurements + tags.actions]
        self._extra = {k: v for k, v in (("trigger", tags.trigger), ("heartbeat", tags.heartbeat),
                                          ("enable", tags.enable)) if v}  # fmt: skip
        self._reads += list(self._extra.values())
        self.served = 0
        self.beat = 0
        self.outages = 0
        self._trigger: Any = None
        self._beat_seen: Any = None
        self._beat_same, self._beat_wall = 0, time.monotonic()
        self._stamp: list[Any] = [None] * n_obs
        self._stamp_at = np.zeros(n_obs)
        self._last = np.full(n_obs, np.nan)
        self._same = np.zeros(n_obs, dtype=np.int64)
        self._good = np.full(n_obs, np.nan)
        self._pending = False
        self._prev_safe = np.zeros((1, n_obs))
        self._written: np.ndarray | None = None
        self._write_fault: str | None = None
        self._tick = 0.0
        self._repeat = False
        self._served_trigger: Any = None

    # ------------------------------------------------------------------------------- public

    async def run(self) -> dict[str, Any]:
        """Serve until ``samples`` are served or ``stop`` is set; returns counts.

        Raises:
            LiveError: At start, before anything is written (unreachable, refused, a missing
                node, a unit the server contradicts, MVs whose value in place cannot be read);
                later, only when ``max_outage_s`` passes without a connection.
        """
        self.wire = await connect(self.endpoint, self.security, timeout=self.options.timeout_s)
        try:
            await self._check(self.wire)
            readings = await self._read()
            in_place = self._in_place(readings)
            if not np.isfinite(in_place).all():
                bad = [t.signal for t, v in zip(self.tags.actions, in_place, strict=True)
                       if not np.isfinite(v)]  # fmt: skip
                raise LiveError(
                    f"cannot read the value in place of {', '.join(bad)} at {self.endpoint}; "
                    "nothing was written"
                )
            self._warm_up(readings)
            self.controller.reset([np.random.default_rng(0)])  # HOFLON draws nothing
            self.supervisor.reset(1, in_place[None, :])
            self._written = in_place.copy()
            self._tick = time.monotonic() + self.period
            start = time.perf_counter()  # the warm-up took time: read the sample afresh
            await self._serve(await self._read(), start, missed=0, timed_out=False)
        except WireError as err:
            await self.wire.close()
            raise LiveError(f"lost {self.endpoint} while starting: {err}") from None
        except BaseException:
            await self.wire.close()
            raise
        try:
            while not self._finished():
                try:
                    if self.wire is None:
                        await self._reconnect()
                        if self.wire is None:
                            break
                    got = await self._next()
                    if got is not None:
                        await self._serve(*got)
                except WireError as err:
                    await self._lost(str(err))
        finally:
            if self.wire is not None:
                await self._goodbye()
                await self.wire.close()
        return {"served": self.served, "outages": self.outages, "heartbeat": self.beat}

    def _warm_up(self, readings: list[Reading]) -> None:
        """One throw-away decision, so the first served one is not late for compiling kernels."""
        spec = self.spec
        phys = np.array([_number(r.value) for r in readings[: spec.n_observations]])
        scaled = np.array([s.to_scaled(v) for s, v in zip(spec.observations, phys, strict=True)])
        self.controller.reset([np.random.default_rng(0)])
        try:
            self.controller.propose(np.where(np.isfinite(scaled), scaled, 0.0)[None, :])
        except Exception:  # noqa: BLE001 - the served sample will meet (and log) it again
            pass

    # ------------------------------------------------------------------------------ reading

    def _finished(self) -> bool:
        done = self.options.samples is not None and self.served >= self.options.samples
        return done or (self.stop is not None and self.stop.is_set())

    async def _check(self, wire: Wire) -> None:
        tags = self.tags
        named = {t.read_node: f"signal {t.signal}" for t in tags.measurements + tags.actions}
        named.update({t.node: f"MV {t.signal}" for t in tags.actions})
        named.update({t.recommendation: f"recommendation of {t.signal}" for t in tags.actions
                      if t.recommendation})  # fmt: skip
        named.update({node: what for what, node in self._extra.items()})
        named.update({node: f"status {what}" for what, node in tags.status.items()})
        await wire.check_nodes({k: v for k, v in named.items() if k})
        units = await wire.units([t.node for t in tags.measurements + tags.actions])
        for tag in tags.measurements + tags.actions:
            if tag.node in units and units[tag.node] != tag.unit:
                raise LiveError(
                    f"{tags.source}: the server publishes {tag.signal} ({tag.node}) in "
                    f"'{units[tag.node]}', the plant's unit is '{tag.unit}'"
                )

    async def _read(self) -> list[Reading]:
        assert self.wire is not None
        return await self.wire.read(self._reads)

    def _reading(self, readings: list[Reading], what: str) -> Reading | None:
        if what not in self._extra:
            return None
        return readings[len(self.tags.measurements) + len(self.tags.actions)
                        + list(self._extra).index(what)]  # fmt: skip

    def _in_place(self, readings: list[Reading]) -> np.ndarray:
        """Scaled value in place of every MV (NaN where it cannot be read)."""
        n_obs, out = self.spec.n_observations, []
        for j, signal in enumerate(self.spec.actions):
            r = readings[n_obs + j]
            out.append(float(signal.to_scaled(_number(r.value))) if r.good else math.nan)
        return np.asarray(out)

    def _trigger_of(self, readings: list[Reading]) -> Any:
        r = self._reading(readings, "trigger")
        if r is None:
            return None
        if self.tags.trigger_kind == "timestamp":
            return r.value if hasattr(r.value, "timestamp") else r.source_time
        return r.value

    async def _next(self) -> tuple[list[Reading], float, int, bool] | None:
        """Wait for the next sample; returns (readings, start time, missed samples, timed out)."""
        if self.tags.trigger_kind == "clock":
            await asyncio.sleep(max(0.0, self._tick - time.monotonic()))
            self._tick += self.period
            start = time.perf_counter()
            return await self._read(), start, 0, False
        # a trigger is due once a period; overdue by heartbeat_timeout periods, the plant stopped
        deadline = time.monotonic() + (1.0 + self.tags.heartbeat_timeout) * self.period
        while True:
            start = time.perf_counter()
            readings = await self._read()
            trigger = self._trigger_of(readings)
            if trigger != self._trigger and trigger is not None:
                return readings, start, self._missed(trigger), False
            if time.monotonic() > deadline:
                return readings, start, 0, True
            if self._finished():
                return None
            await asyncio.sleep(self.poll)

    def _missed(self, trigger: Any) -> int:
        old = self._trigger
        if old is None:
            return 0
        if self.tags.trigger_kind == "timestamp":
            return max(0, round((trigger - old).total_seconds() / self.period) - 1)
        try:
            return max(0, int(trigger) - int(old) - 1)
        except (TypeError, ValueError):
            return 0

    # ---------------------------------------------------------------------------- a sample

    def _measure(self, readings: list[Reading], trigger: Any) -> tuple[np.ndarray, ...]:
        """Physical values (Bad: last good), Bad flags, ages in samples, problems (text)."""
        tags, spec = self.tags, self.spec
        n_obs = spec.n_observations
        phys, bad, age = np.full(n_obs, np.nan), np.zeros(n_obs, bool), np.zeros(n_obs)
        problems: list[str] = []
        now_trigger = _number(trigger) if tags.trigger_kind == "counter" else math.nan
        for j, tag in enumerate(tags.measurements):
            r = readings[j]
            value = _number(r.value)
            if r.good:
                self._good[j] = value
            else:
                bad[j], value = True, self._good[j]
                problems.append(f"{tag.signal}: {r.status}")
            phys[j] = value
            if r.source_time != self._stamp[j] or self.served == 0:
                self._stamp[j], self._stamp_at[j] = r.source_time, now_trigger
            if tags.trigger_kind == "counter" and math.isfinite(now_trigger):
                age[j] = now_trigger - self._stamp_at[j]
            elif r.source_time is not None:
                ref = trigger if tags.trigger_kind == "timestamp" and trigger is not None else None
                now = ref.timestamp() if ref is not None else time.time()
                age[j] = (now - r.source_time.timestamp()) / self.period
            same = r.good and value == self._last[j]  # a Bad tag's held value is not frozen
            if not self._repeat:  # the same sample served again (after a lost write) is no news
                self._same[j] = self._same[j] + 1 if same else 0
            self._last[j] = value
            if age[j] > self.supervisor.config.stale_samples:
                problems.append(f"{tag.signal}: source timestamp {age[j]:g} samples old")
            if tags.frozen_after and self._same[j] >= tags.frozen_after:
                age[j] = math.inf
                problems.append(f"{tag.signal} unchanged for {self._same[j]} samples")
            if not math.isfinite(value):
                problems.append(f"{tag.signal} is not a number")
            elif not tag.low <= value <= tag.high:
                problems.append(
                    f"{tag.signal}={value:g} {tag.unit} outside [{tag.low:g}, {tag.high:g}]"
                )
        return phys, bad, age, np.asarray(problems, dtype=object)

    def _heartbeat_ok(self, readings: list[Reading], timed_out: bool) -> bool:
        r = self._reading(readings, "heartbeat")
        if r is None:
            return not timed_out
        if r.good and r.value != self._beat_seen:
            self._beat_seen, self._beat_same, self._beat_wall = r.value, 0, time.monotonic()
        elif self.served > 0 and not self._repeat:
            self._beat_same += 1
        limit = self.tags.heartbeat_timeout
        if self.tags.trigger_kind != "clock":  # the plant's trigger paces the samples
            return not timed_out and self._beat_same <= limit
        wall = (time.monotonic() - self._beat_wall) / self.period
        return self._beat_same <= limit and wall <= limit

    async def _serve(self, readings: list[Reading], start: float, missed: int,
                     timed_out: bool) -> None:  # fmt: skip
        """One served sample (module docstring, steps 2 to 5)."""
        from hoflon_cli.control.supervisor import Health

        spec, sup, read_done = self.spec, self.supervisor, time.perf_counter()
        trigger = self._trigger_of(readings)
        self._repeat = trigger is not None and trigger == self._served_trigger
        phys, bad, age, problems = self._measure(readings, trigger)
        self._trigger = trigger if trigger is not None else self._trigger
        scaled = np.array([s.to_scaled(v) for s, v in zip(spec.observations, phys, strict=True)])
        safe = np.where(np.isfinite(scaled), scaled, 0.0)[None, :]
        in_place = self._in_place(readings)
        applied = self._applied(in_place)
        if self._pending:  # the previous step, with what was really in place during it
            self.controller.commit(applied[None, :], observations=self._prev_safe)
        decided, decision, error = time.perf_counter(), None, self._write_fault
        try:
            decision = self.controller.propose(safe)
        except Exception as err:  # noqa: BLE001 - a failing decision is a fault, not a crash
            error = f"{type(err).__name__}: {one_line(err)}"
        self._pending, self._prev_safe, self._write_fault = True, safe, None
        decide_s = time.perf_counter() - decided
        elapsed = time.perf_counter() - start + missed * self.period
        enable = self._reading(readings, "enable")
        enabled = enable is None or (enable.good and bool(enable.value))
        beat_ok = self._heartbeat_ok(readings, timed_out)
        sup.applied = applied[None, :].copy()
        health = Health(bad_status=bad[None, :], age_samples=age[None, :],
                        heartbeat_ok=np.array([beat_ok]), enabled=np.array([enabled]),
                        decision_seconds=elapsed, decision_error=error)  # fmt: skip
        verdict = sup.step(scaled[None, :], decision, health)
        supervised = time.perf_counter()
        record = self._record(phys, scaled, bad, age, in_place, decision, verdict)
        details = list(problems)
        if missed:
            details.append(f"missed {missed} sample(s)")
        if elapsed > sup.config.decision_budget_s:
            details.append(f"late: {elapsed:.3f} s after the trigger")
        phi = float(np.asarray(decision.terms.phi_lat)[0]) if decision is not None else math.nan
        if sup.phi_threshold is not None and phi > sup.phi_threshold:
            details.append(f"far off the data: φ_lat {phi:.4g} > {sup.phi_threshold:.4g}")
        if not beat_ok:
            details.append("the plant's heartbeat stopped")
        if not enabled:
            details.append("disabled by the operator")
        if error:
            details.append(error)
        record.update(trigger=_plain(trigger), missed=missed, late=bool(elapsed >
                      sup.config.decision_budget_s), heartbeat_ok=beat_ok, enabled=enabled,
                      detail="; ".join(details))  # fmt: skip
        try:
            write_error = await self._write(verdict, decision, trigger)
        except WireError as err:
            # the decision may not have reached the plant: log it as such, and serve the
            # plant's sample again once reconnected (a plant stepping on writes waits for one)
            record.update(written=False, write_error=f"connection lost: {err}")
            self._trigger = None
            self.sink(record)
            raise
        done = time.perf_counter()
        record.update(write_error=write_error, read_ms=1e3 * (read_done - start),
                      decide_ms=1e3 * decide_s, supervise_ms=1e3 * (supervised - decided - decide_s),
                      write_ms=1e3 * (done - supervised), sample_ms=1e3 * (done - start))  # fmt: skip
        self.served += 1
        self._served_trigger = trigger
        self.sink(record)

    def _applied(self, in_place: np.ndarray) -> np.ndarray:
        """The MVs in place, scaled: what was written when the plant confirms it, else read."""
        written = self._written if self._written is not None else in_place
        if not np.isfinite(in_place).all():
            return written.copy()
        span = self.spec.action_high - self.spec.action_low
        if np.all(np.abs(in_place - written) <= 1e-9 * span):
            return written.copy()  # the same, up to the physical-units round trip
        sup = self.supervisor
        if sup.mode[0] == "fallback" and sup.fallback is not None and self.served:
            # someone else moved the MVs (the plant's own loops, an operator): the fallback PI
            # restarts from what is there, so its next move is bumpless
            sup.fallback.back_initialise(np.array([0]), self._prev_safe, in_place[None, :])
        self._written = in_place.copy()
        return in_place.copy()

    def _record(self, phys: np.ndarray, scaled: np.ndarray, bad: np.ndarray, age: np.ndarray,
                in_place: np.ndarray, decision: Any, verdict: Any) -> dict[str, Any]:  # fmt: skip
        spec = self.spec
        record: dict[str, Any] = {
            "sample": self.served, "time": time.time(), "service_mode": self.options.mode,
            "mode": str(verdict.mode[0]), "reason": str(verdict.reason[0]),
            "last_reason": str(verdict.last_reason[0]), "clamped": bool(verdict.clamped[0]),
            "written": self.options.mode == "control",
        }  # fmt: skip
        for j, s in enumerate(spec.observations):
            record.update({s.name: phys[j], f"{s.name}_scaled": scaled[j],
                           f"{s.name}_bad": bool(bad[j]), f"{s.name}_age": float(age[j])})  # fmt: skip
        terms = decision.terms if decision is not None else None
        for j, s in enumerate(spec.actions):
            proposed = decision.actions[0, j] if decision is not None else math.nan
            record.update({f"{s.name}_in_place": float(s.to_physical(in_place[j])),
                           f"{s.name}_proposed": float(proposed),
                           s.name: float(verdict.actions[0, j]),
                           f"{s.name}_phys": float(s.to_physical(verdict.actions[0, j]))})  # fmt: skip
        for name in ("q_hat", "phi_lat", "move_sq", "value", "manifold", "move", "total"):
            value = getattr(terms, name, None) if terms is not None else None
            key = name if name in ("q_hat", "phi_lat", "move_sq") else f"term_{name}"
            record[key] = float(np.asarray(value)[0]) if value is not None else math.nan
        record["objective"] = record.pop("term_total")
        record["n_evaluations"] = int(decision.n_evaluations[0]) if decision is not None else 0
        return record

    # ------------------------------------------------------------------------------ writing

    async def _write(self, verdict: Any, decision: Any, trigger: Any) -> str:
        """The one batched write of a sample; returns the failures ("" when all took)."""
        spec, tags = self.spec, self.tags
        nodes: list[str] = []
        values: list[Any] = []
        actions = verdict.actions[0]
        physical = [float(s.to_physical(a)) for s, a in zip(spec.actions, actions, strict=True)]
        if self.options.mode == "control":
            inside = np.isfinite(actions).all() and np.all(
                (actions >= spec.action_low) & (actions <= spec.action_high)
            )
            if inside:  # the supervisor clamps; this refuses anything it could have missed
                nodes += [t.node for t in tags.actions]
                values += physical
            else:
                self._write_fault = "refused to write MVs outside the action box"
        for tag, value in zip(tags.actions, physical, strict=True):
            if tag.recommendation:
                nodes.append(tag.recommendation)
                values.append(value)
        self.beat += 1
        terms = decision.terms if decision is not None else None
        status = {
            "mode": f"{self.options.mode}/{verdict.mode[0]}",
            "phi_lat": float(np.asarray(terms.phi_lat)[0]) if terms is not None else math.nan,
            "q_hat": float(np.asarray(terms.q_hat)[0]) if terms is not None else math.nan,
            "reason": str(verdict.last_reason[0]),
            "sample": int(_number(trigger)) if isinstance(_plain(trigger), int) else self.served,
            "heartbeat": self.beat,
        }
        for name in ("mode", "phi_lat", "q_hat", "reason", "sample", "heartbeat"):  # beat last
            if name in tags.status:
                nodes.append(tags.status[name])
                values.append(status[name])
        assert self.wire is not None
        results = await self.wire.write(nodes, values)
        failed = [f"{n}: {r}" for n, r in zip(nodes, results, strict=True) if r != "Good"]
        if self.options.mode == "control" and any(
            n in {t.node for t in tags.actions} for n, r in zip(nodes, results, strict=True)
            if r != "Good"
        ):  # fmt: skip
            self._write_fault = f"the plant refused an MV write ({failed[0]})"
        if self.options.mode == "control" and not self._write_fault:
            self._written = actions.copy()
        return "; ".join(failed)

    async def _goodbye(self) -> None:
        """On the way out, say so in the mode tag (the MVs stay where they are)."""
        if "mode" in self.tags.status and self.wire is not None:
            try:
                await self.wire.write([self.tags.status["mode"]], [f"{self.options.mode}/stopped"])
            except WireError:
                pass

    # --------------------------------------------------------------------------- outages

    async def _lost(self, why: str) -> None:
        """The connection failed: fallback now, log the sample, forget the connection."""
        self.outages += 1
        if self.wire is not None:
            await self.wire.close()
        self.wire = None
        self._outage_record(f"connection lost: {why}")

    def _outage_record(self, detail: str) -> None:
        from hoflon_cli.control.supervisor import Health

        sup, spec = self.supervisor, self.spec
        was = sup.mode[0]
        nan = np.full((1, spec.n_observations), np.nan)
        verdict = sup.step(nan, None, Health(heartbeat_ok=np.array([False]),
                                             decision_error="connection lost"))  # fmt: skip
        if was == "hoflon":  # the supervisor saw NaN; the cause is the connection
            sup.last_reason[:] = "connection"
        record: dict[str, Any] = {
            "sample": self.served, "time": time.time(), "service_mode": self.options.mode,
            "mode": "fallback", "reason": "connection", "last_reason": str(sup.last_reason[0]),
            "clamped": False, "written": False, "detail": detail, "trigger": None,
            "missed": 0, "late": False, "heartbeat_ok": False, "enabled": False,
            "write_error": "", "sample_ms": math.nan,
        }  # fmt: skip
        for j, s in enumerate(spec.actions):
            record[s.name] = float(verdict.actions[0, j])
        self.sink(record)

    async def _reconnect(self) -> None:
        """Try again every period (logging each lost one) until connected or told to stop."""
        lost_at = time.monotonic()
        while not self._finished():
            try:
                wire = await connect(self.endpoint, self.security,
                                     timeout=min(self.options.timeout_s, max(self.period, 0.5)))  # fmt: skip
                await self._check(wire)
            except LiveError as err:
                waited = time.monotonic() - lost_at
                if self.options.max_outage_s is not None and waited > self.options.max_outage_s:
                    raise LiveError(
                        f"no connection to {self.endpoint} for {waited:.0f} s: {err}"
                    ) from None
                self._outage_record(f"reconnecting: {err}")
                await asyncio.sleep(min(self.period, 1.0))
                continue
            except WireError:
                continue
            self.wire = wire
            return


def _number(value: Any) -> float:
    """A reading's value as a float (NaN when it is not a number)."""
    if isinstance(value, bool) or value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _plain(value: Any) -> Any:
    """A trigger value as a JSON/parquet-friendly scalar."""
    if hasattr(value, "timestamp"):
        return float(value.timestamp())
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int | float):
        return value
    return str(value)

"""The virtual plant: one simulator episode served on OPC UA, with faults on request.

``hoflon plant-server`` runs it; the tests and ``benchmarks/bench_serve.py`` run it in a thread.
It publishes the plant's measurements in physical units under the nodes of a tag map (the
shipped one by default), with source timestamps and ``EngineeringUnits``, counts its trigger
and heartbeat, accepts writes of the manipulated variables, the service's status tags and the
operator's enable switch, and steps the simulator:

* **on write** (default): as soon as the service has written its heartbeat (the last tag of its
  one batched write), with the MVs then in place — as fast as the service decides;
* **on a clock** (``clock=FACTOR``): every ``dt_seconds / FACTOR`` seconds from the service's
  first write on, with whatever MVs are in place then, like a real plant: a late write simply
  misses its sample.

Episode ``i`` of ``seed`` is the same episode ``hoflon control`` evaluates: its generator is
``default_rng(episode_seeds(seed, i + 1, purpose)[i])``, drawn in the simulator's own order, so
the same decisions give the same rewards.

Faults (:mod:`~hoflon_cli.live.faults`) are scheduled at construction or written, as text, into
the ``<short>.faults.command`` node at run time; measurement faults corrupt only what is
published (the simulated plant goes on), network faults act on the :class:`~hoflon_cli.live.
network.Relay` every client connects through. Every MV write is logged (:attr:`VirtualPlant.
writes`), and an MV outside its bounds is clipped and counted in :attr:`VirtualPlant.violations`
(the tests require none).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.live import LiveError
from hoflon_cli.live.faults import Fault, parse_fault
from hoflon_cli.live.opcua import one_line
from hoflon_cli.live.security import PasswordUsers, ServerSecurity, TrustList, certificate_uri

if TYPE_CHECKING:
    from hoflon_cli.live.tagmap import TagMap
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = ["ServerSecurity", "VirtualPlant", "PlantThread", "free_port"]

NAMESPACE = "urn:hoflon:virtual-plant"
"""The namespace the virtual plant registers first (index 2, as the shipped tag maps expect)."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket() as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


@dataclass
class _Node:
    node: Any
    id: Any
    kind: str


@dataclass
class _Published:
    step: int = -1
    values: dict[int, float] = field(default_factory=dict)


class VirtualPlant:
    """A simulator episode behind an OPC UA server (module docstring).

    Args:
        plant: A plant with a simulator.
        tags: The tag map whose nodes are served.
        seed: Root seed of the evaluation episodes.
        episode: Which episode of ``seed`` (``hoflon control``'s run id).
        purpose: "evaluation" or "validation" episodes.
        n_steps: Episode length (default: the plant's).
        clock: Real-time factor of a clock-driven plant (None: step on the service's writes).
        security: How clients are checked.
        port: Public port (0: a free one).
        faults: Faults scheduled from the start.
        network: Put the fault relay in front of the server (off: clients connect directly;
            network faults then cannot be injected).
    """

    def __init__(
        self,
        plant: PlantDefinition,
        tags: TagMap,
        *,
        seed: int = 0,
        episode: int = 0,
        purpose: str = "evaluation",
        n_steps: int | None = None,
        clock: float | None = None,
        security: ServerSecurity | None = None,
        port: int = 0,
        faults: Sequence[Fault] = (),
        network: bool = True,
    ) -> None:
        from hoflon_cli.config import load_config
        from hoflon_cli.control.config import ControlConfig
        from hoflon_cli.control.decision import initial_action

        self.plant, self.tags, self.spec = plant, tags, plant.spec
        if clock is not None and not clock > 0:
            raise LiveError(f"--clock must be positive, got {clock}")
        if clock is None and "heartbeat" not in tags.status:
            raise LiveError(
                f"{tags.source}: a plant that steps on the service's writes needs [status] "
                "heartbeat (or run it on a clock)"
            )
        self.clock = clock
        self.period = None if clock is None else self.spec.dt_seconds / clock
        self.security = security or ServerSecurity(insecure=True)
        self.security.check()
        self.port, self.network = int(port), network
        control = load_config(ControlConfig, plant, "control")
        self.initial = np.asarray(initial_action(self.spec, control), float)  # scaled MVs
        self._episode(seed, episode, purpose, n_steps, faults)
        self.done = asyncio.Event()
        self._written = asyncio.Event()
        self._beat = 0
        self._published = _Published()
        self._nodes: dict[str, _Node] = {}
        self.server: Any = None
        self.relay: Any = None
        self.endpoint = ""
        self._tasks: set[asyncio.Task[Any]] = set()

    def _episode(self, seed: int, episode: int, purpose: str, n_steps: int | None,
                 faults: Sequence[Fault]) -> None:  # fmt: skip
        """Set up episode ``episode`` of ``seed`` (not yet drawn: :meth:`_begin` does)."""
        from hoflon_cli.evaluate.closed_loop import episode_seeds

        if episode < 0:
            raise LiveError(f"--episode must be >= 0, got {episode}")
        self.simulator = self.plant.make_simulator(n_steps=n_steps)
        self.n_steps = self.simulator.n_steps
        ep = episode_seeds(seed, episode + 1, purpose)[episode]
        self.batch = self.simulator.batch([np.random.default_rng(ep)])
        self.faults: list[Fault] = list(faults)
        self.in_place = self.initial.copy()
        self.k = 0
        self.observations: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.writes: list[tuple[int, str, float]] = []
        """Every MV write: (step, signal, physical value)."""
        self.violations: list[str] = []
        self._published = _Published()

    async def _begin(self) -> None:
        """Draw the initial state and the first measurement; publish step 0."""
        self.batch.reset_state()
        self.observations.append(self.batch.observe()[0].copy())
        await self._publish()

    async def restart(self, *, seed: int = 0, episode: int = 0, purpose: str = "evaluation",
                      n_steps: int | None = None, faults: Sequence[Fault] = (),
                      clock: float | None = None) -> None:  # fmt: skip
        """Serve another episode on the same server (its MVs back at the initial action).

        ``clock`` as in the constructor (None: step on the service's writes).

        Starting an OPC UA server costs seconds (its standard address space); tests and
        benchmarks serve many short episodes on one.
        """
        from asyncua import ua

        if clock is not None and not clock > 0:
            raise LiveError(f"--clock must be positive, got {clock}")
        self.clock, self.period = clock, None if clock is None else self.spec.dt_seconds / clock
        self._episode(seed, episode, purpose, n_steps, faults)
        self._written.clear()
        self.done.clear()
        if self.relay is not None:
            self.relay.delay = 0.0
            self.relay.drop()  # a new episode, new clients
        for j, tag in enumerate(self.tags.actions):
            phys = float(self.spec.actions[j].to_physical(self.initial[j]))
            await self._write(tag.node, phys, ua.VariantType.Double)
        if self.tags.enable:
            await self._write(self.tags.enable, True, ua.VariantType.Boolean)
        self.writes.clear()
        await self._begin()

    # ----------------------------------------------------------------------------- serving

    async def start(self) -> str:
        """Build the address space, start listening; returns the endpoint URL."""
        from asyncua import Server, ua

        from hoflon_cli.live.network import Relay

        self.done, self._written = asyncio.Event(), asyncio.Event()  # bound to this loop
        users = PasswordUsers(self.security.user, self.security.password)
        server = Server(user_manager=users)
        await server.init()
        server.set_server_name(f"hoflon virtual plant: {self.spec.id}")
        public = self.port or free_port()
        path = f"/hoflon/{self.spec.short}"
        self.endpoint = f"opc.tcp://127.0.0.1:{public}{path}"
        server.set_endpoint(self.endpoint)
        if self.network:
            server.socket_address = ("127.0.0.1", 0)
        await self._secure(server)
        needed = max(ua.NodeId.from_string(n).NamespaceIndex for n in self.tags.nodes())
        index = await server.register_namespace(NAMESPACE)  # 2: after OPC UA's and the server's
        while index < needed:  # a tag map may use higher namespace indices
            index = await server.register_namespace(f"{NAMESPACE}:{index + 1}")
        self.server = server
        await self._build()
        try:
            await server.start()
        except OSError as err:
            raise LiveError(f"cannot listen on 127.0.0.1:{public}: {one_line(err)}") from None
        if self.network:
            self.relay = Relay(server.bserver.port, public)
            try:
                await self.relay.start()
            except OSError as err:
                await server.stop()
                raise LiveError(f"cannot listen on 127.0.0.1:{public}: {one_line(err)}") from None
        await self._begin()
        self._spawn(self._heartbeat_timer())
        return self.endpoint

    async def run(self) -> None:
        """Step the episode to its end (on writes or on the clock).

        A clock starts with the service's first write, so that an episode is not over before
        the service is there; from then on the plant waits for nobody.
        """
        if self.period is not None:
            await self._written.wait()
            self._written.clear()
        while self.k < self.n_steps:
            if self.period is None:
                await self._written.wait()
                self._written.clear()
                await asyncio.sleep(0.001)  # the answer to that write leaves first
            else:
                await asyncio.sleep(self.period)
            await self._step()
            await self._publish()
        self.done.set()

    async def stop(self) -> None:
        """Stop listening and drop every client."""
        for task in list(self._tasks):
            task.cancel()
        if self.relay is not None:
            await self.relay.stop()
        if self.server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.server.stop(), timeout=3.0)

    def inject(self, fault: Fault) -> None:
        """Schedule a fault (its start is a step of this episode)."""
        if fault.kind in ("drop", "kill", "slow") and self.relay is None:
            raise LiveError(f"fault {fault}: network faults need the relay (network=True)")
        self.faults.append(fault)

    # ---------------------------------------------------------------------------- internals

    async def _secure(self, server: Any) -> None:
        from asyncua import ua

        sec = self.security
        if sec.insecure:
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        else:
            server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
            await server.load_certificate(str(sec.cert))
            await server.load_private_key(str(sec.key))
            uri = certificate_uri(Path(sec.cert))
            if uri:
                await server.set_application_uri(uri)
            server.set_certificate_validator(TrustList(sec.trusted()))
        if sec.user:
            server.set_identity_tokens([ua.UserNameIdentityToken])

    async def _variable(self, text: str, kind: str, value: Any, variant: Any, *,
                        writable: bool = False, unit: str = "") -> None:  # fmt: skip
        from asyncua import ua

        if text in self._nodes:
            return
        node_id = ua.NodeId.from_string(text)
        objects = self.server.nodes.objects
        node = await objects.add_variable(node_id, f"{node_id.NamespaceIndex}:{text.split('=', 2)[-1]}",
                                          ua.Variant(value, variant))  # fmt: skip
        if writable:
            await node.set_writable()
        if unit:
            info = ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
                                    UnitId=-1, DisplayName=ua.LocalizedText(unit),
                                    Description=ua.LocalizedText(unit))  # fmt: skip
            await node.add_property(node_id.NamespaceIndex, "0:EngineeringUnits", info)
        self._nodes[text] = _Node(node, node_id, kind)

    async def _build(self) -> None:
        from asyncua import ua

        tags, spec = self.tags, self.spec
        dbl, i64, txt = ua.VariantType.Double, ua.VariantType.Int64, ua.VariantType.String
        for tag in tags.measurements:
            await self._variable(tag.node, "measurement", 0.0, dbl, unit=tag.unit)
        for j, tag in enumerate(tags.actions):
            phys = float(spec.actions[j].to_physical(self.initial[j]))
            await self._variable(tag.node, f"mv:{j}", phys, dbl, writable=True, unit=tag.unit)
            if tag.readback:
                await self._variable(tag.readback, f"readback:{j}", phys, dbl, unit=tag.unit)
            if tag.recommendation:
                await self._variable(tag.recommendation, "recommendation", phys, dbl, writable=True)
        if tags.trigger:
            if tags.trigger_kind == "timestamp":
                await self._variable(tags.trigger, "trigger", datetime.now(timezone.utc),
                                     ua.VariantType.DateTime)  # fmt: skip
            else:
                await self._variable(tags.trigger, "trigger", 0, i64)
        if tags.heartbeat:
            await self._variable(tags.heartbeat, "heartbeat", 0, i64)
        if tags.enable:
            await self._variable(tags.enable, "enable", True, ua.VariantType.Boolean, writable=True)
        kinds = {"mode": txt, "reason": txt, "heartbeat": i64, "sample": i64}
        for name, text in tags.status.items():
            await self._variable(text, f"status:{name}", "" if kinds.get(name) is txt else
                                 (0 if kinds.get(name) is i64 else math.nan),
                                 kinds.get(name, dbl), writable=True)  # fmt: skip
        prefix = _prefix(tags, spec.short)
        await self._variable(f"{prefix}.step", "info", 0, i64)
        await self._variable(f"{prefix}.reward", "info", math.nan, dbl)
        await self._variable(f"{prefix}.done", "info", False, ua.VariantType.Boolean)
        await self._variable(f"{prefix}.faults.command", "command", "", txt, writable=True)
        await self._variable(f"{prefix}.faults.active", "info", "", txt)
        self._info = {k: f"{prefix}.{k}" for k in ("step", "reward", "done", "faults.active")}
        for entry in self._nodes.values():
            if entry.kind.startswith("mv:"):
                self.server.set_attribute_value_setter(
                    entry.id, self._mv_setter(int(entry.kind[3:]))
                )
            elif entry.kind == "status:heartbeat":
                self.server.set_attribute_value_setter(entry.id, self._beat_setter)
            elif entry.kind == "command":
                self.server.set_attribute_value_setter(entry.id, self._command_setter)

    def _mv_setter(self, j: int) -> Any:
        name = self.spec.actions[j].name

        def setter(node: Any, attr: Any, value: Any) -> None:
            node.attributes[attr].value = value
            node.attributes[attr].value_callback = None
            v = value.Value.Value if value.Value is not None else None
            self.writes.append((self.k, name, math.nan if v is None else float(v)))

        return setter

    def _beat_setter(self, node: Any, attr: Any, value: Any) -> None:
        node.attributes[attr].value = value
        node.attributes[attr].value_callback = None
        self._written.set()

    def _command_setter(self, node: Any, attr: Any, value: Any) -> None:
        node.attributes[attr].value = value
        text = str(value.Value.Value or "").strip() if value.Value is not None else ""
        if text == "clear":
            self.faults = []
        elif text:
            try:
                self.inject(parse_fault(text, self.spec.observation_names, next_step=self.k + 1))
            except LiveError as err:
                self.violations.append(f"fault command refused: {err}")
                return
            for fault in self.faults:  # a network fault asked for now acts now
                if fault.start == self.k + 1 and fault.kind in ("drop", "kill"):
                    self._network(fault)

    def _read_actions(self) -> np.ndarray:
        spec, out = self.spec, self.in_place.copy()
        for j, tag in enumerate(self.tags.actions):
            dv = self.server.read_attribute_value(self._nodes[tag.node].id)
            v = dv.Value.Value if dv.Value is not None else None
            signal = spec.actions[j]
            if v is None or not math.isfinite(float(v)):
                self.violations.append(f"step {self.k}: {signal.name} is not a number ({v!r})")
                continue
            a = float(signal.to_scaled(float(v)))
            if not signal.low - 1e-9 <= a <= signal.high + 1e-9:
                self.violations.append(f"step {self.k}: {signal.name}={v!r} outside its bounds")
            out[j] = min(max(a, signal.low), signal.high)
        return out

    async def _step(self) -> None:
        """Integrate one interval with the MVs in place (in a worker thread: meanwhile the
        server keeps answering, as a control system does while its plant moves)."""
        self.in_place = self._read_actions()
        loop = asyncio.get_running_loop()
        result = await loop.run_in_executor(None, self.batch.step, self.in_place[None, :])
        self.actions.append(self.in_place.copy())
        self.rewards.append(float(result.reward[0]))
        self.observations.append(result.observation[0].copy())
        self.k += 1

    def _active(self, kind: str, signal: str = "") -> list[Fault]:
        return [
            f for f in self.faults if f.kind == kind and f.signal == signal and f.active(self.k)
        ]

    async def _write(self, text: str, value: Any, variant: Any, status: Any = None,
                     stamp: datetime | None = None) -> None:  # fmt: skip
        from asyncua import ua

        dv = ua.DataValue(ua.Variant(value, variant), StatusCode=status or ua.StatusCode(0),
                          SourceTimestamp=stamp or datetime.now(timezone.utc))  # fmt: skip
        await self.server.write_attribute_value(self._nodes[text].id, dv)

    async def _publish(self) -> None:
        """Publish step k's measurement (faults applied), then the trigger and heartbeat."""
        from asyncua import ua

        now, dbl = datetime.now(timezone.utc), ua.VariantType.Double
        obs, spec, tags = self.observations[-1], self.spec, self.tags
        for j, tag in enumerate(tags.measurements):
            name, value = spec.observations[j].name, _wire_value(spec.observations[j], obs[j])
            active = {f.kind for f in self.faults if f.signal == name and f.active(self.k)}
            if "stale" in active:
                continue  # neither value nor timestamp move
            if "frozen" in active:
                value = self._published.values.get(j, value)
            if "nan" in active:
                value = math.nan
            if "oob" in active:
                value = tag.high + 10.0 * (tag.high - tag.low)
            bad = ua.StatusCode(ua.StatusCodes.BadSensorFailure) if "bad" in active else None
            await self._write(tag.node, value, dbl, bad, now)
            self._published.values[j] = value
        for j, tag in enumerate(tags.actions):
            if tag.readback:
                phys = float(spec.actions[j].to_physical(self.in_place[j]))
                await self._write(tag.readback, phys, dbl, stamp=now)
        if tags.enable:
            for fault in self.faults:
                start = fault.start or 0
                if fault.kind == "disable" and self.k in (start, start + fault.steps):
                    on = self.k == start + fault.steps  # off at its start, on at its end
                    await self._write(tags.enable, on, ua.VariantType.Boolean)
        if not self._active("heartbeat"):
            self._beat += 1
        if tags.heartbeat:
            await self._write(tags.heartbeat, self._beat, ua.VariantType.Int64, stamp=now)
        info = self._info
        await self._write(info["step"], self.k, ua.VariantType.Int64)
        reward = self.rewards[-1] if self.rewards else math.nan
        await self._write(info["reward"], reward, dbl)
        await self._write(info["done"], self.k >= self.n_steps, ua.VariantType.Boolean)
        active = ", ".join(str(f) for f in self.faults if f.active(self.k))
        await self._write(info["faults.active"], active, ua.VariantType.String)
        if tags.trigger:  # last: a reader that sees the new trigger sees all of the sample
            if tags.trigger_kind == "timestamp":
                await self._write(tags.trigger, now, ua.VariantType.DateTime, stamp=now)
            else:
                await self._write(tags.trigger, self.k, ua.VariantType.Int64, stamp=now)
        self._published.step = self.k
        if self.relay is not None:
            slow = [f.seconds for f in self.faults if f.kind == "slow" and f.active(self.k)]
            self.relay.delay = max(slow, default=0.0)
            for fault in self.faults:
                if fault.kind in ("drop", "kill") and fault.start == self.k:
                    self._network(fault)

    def _network(self, fault: Fault) -> None:
        loop = asyncio.get_running_loop()
        if fault.kind == "drop":
            # a moment later, so that the write that made this step gets its answer first
            loop.call_later(0.005, self.relay.drop)
        elif fault.kind == "kill":
            self._spawn(self.relay.outage(fault.seconds))

    async def _heartbeat_timer(self) -> None:
        """Between the samples of a clock the heartbeat keeps counting, as a control system's."""
        from asyncua import ua

        while True:
            await asyncio.sleep(min(0.5, (self.period or 1.0) / 2))
            if self.period is None:  # on writes the heartbeat counts the steps only
                continue
            if self.tags.heartbeat and not self._active("heartbeat"):
                self._beat += 1
                await self._write(self.tags.heartbeat, self._beat, ua.VariantType.Int64)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def trajectory(self) -> dict[str, np.ndarray]:
        """The episode so far: observations y_0 … y_k, actions and rewards of steps 0 … k−1."""
        n_obs, n_act = self.spec.n_observations, self.spec.n_actions
        return {
            "observations": np.array(self.observations).reshape(-1, n_obs),
            "actions": np.array(self.actions).reshape(-1, n_act),
            "rewards": np.array(self.rewards, dtype=float),
        }


def _wire_value(signal: Any, scaled: float) -> float:
    """The physical value to publish for a scaled measurement.

    ``offset + scale·y`` rounded to a double does not always convert back to exactly ``y``;
    within a few units in the last place there is often one that does, and a test plant
    publishes that one, so that ``serve`` decides on exactly the measurement ``hoflon control``
    decides on (a one-ulp difference can tip a near-tie in the decision). Where none exists
    (a small deviation around a large offset) the rounded value stays.
    """
    value = float(signal.to_physical(scaled))
    if not math.isfinite(value) or float(signal.to_scaled(value)) == scaled:
        return value
    for direction in (math.inf, -math.inf):
        near = value
        for _ in range(4):
            near = math.nextafter(near, direction)
            if float(signal.to_scaled(near)) == scaled:
                return near
    return value


def _prefix(tags: TagMap, short: str) -> str:
    """``ns=2;s=<short>`` or the trigger's own prefix (where the plant's info nodes go)."""
    node = tags.trigger or tags.measurements[0].node
    head, _, rest = node.rpartition(";")
    ident = rest.split("=", 1)[-1]
    base = ident.split(".", 1)[0] if rest.startswith("s=") and "." in ident else short
    return f"{head};s={base}" if head else f"ns=2;s={base}"


class PlantThread:
    """A :class:`VirtualPlant` on its own event loop in a background thread (tests, benchmarks).

    ``with PlantThread(plant) as handle:`` starts it (``handle.endpoint``) and stops it on exit.
    """

    def __init__(self, plant: VirtualPlant) -> None:
        self.plant = plant
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.endpoint = ""
        self._run: Any = None

    def __enter__(self) -> PlantThread:
        self.thread.start()
        self.endpoint = self.call(self.plant.start(), timeout=30)
        self._run = asyncio.run_coroutine_threadsafe(self.plant.run(), self.loop)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def restart(self, **episode: Any) -> None:
        """Serve another episode (:meth:`VirtualPlant.restart`'s options) and run it."""
        if self._run is not None:
            self._run.cancel()
        self.call(self.plant.restart(**episode))
        self._run = asyncio.run_coroutine_threadsafe(self.plant.run(), self.loop)

    def call(self, coro: Any, timeout: float = 30.0) -> Any:
        """Run ``coro`` on the plant's loop and wait for its result."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def wait_done(self, timeout: float) -> bool:
        """Wait until the episode ended; False on a timeout."""
        try:
            self._run.result(timeout)
        except Exception:  # noqa: BLE001 - a timeout (or the run failed): not done
            return False
        return True

    def stop(self) -> None:
        """Stop the plant and its loop."""
        if not self.thread.is_alive():
            return
        if self._run is not None:
            self._run.cancel()
        with contextlib.suppress(Exception):
            self.call(self.plant.stop(), timeout=10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)

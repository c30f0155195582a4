"""The client side of the wire: security, connecting, one batched read, one batched write.

Everything here speaks OPC UA through ``asyncua`` and nothing else in hoflon does on the client
side, so the service loop sees plain values: :class:`Reading` (value, status, source timestamp)
per node, and a list of status codes per write. Connection problems are :class:`WireError`
(the service sheds to the fallback and reconnects); problems the user must fix before anything
is written — an unreachable endpoint, a refused certificate or password, a node the server does
not have, a unit that contradicts the tag map — are one-line
:class:`~hoflon_cli.live.LiveError`\\ s.

Security: by default the client speaks ``Basic256Sha256`` with Sign & Encrypt, its certificate
and private key and the server's certificate given by path; a user name and password are sent
when given (the server decides whether it wants them). ``insecure`` (no security at all) exists
for localhost demos and must be asked for.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from hoflon_cli.live import LiveError

__all__ = ["ClientSecurity", "Reading", "Wire", "WireError", "connect", "one_line"]

# asyncua logs every refused handshake and dropped socket as an error with a traceback; the
# service reports them itself, in one line, so keep the library quiet below CRITICAL.
for _name in ("asyncua", "asyncua.client", "asyncua.server", "asyncua.common"):
    logging.getLogger(_name).setLevel(logging.CRITICAL)


class WireError(Exception):
    """The connection failed during service (dropped, refused, timed out)."""


@dataclass(frozen=True)
class ClientSecurity:
    """How the service authenticates to the plant's server (module docstring)."""

    insecure: bool = False
    """No security at all (only when asked for)."""
    cert: Path | None = None
    """The client's certificate (PEM or DER)."""
    key: Path | None = None
    """The client's private key (PEM or DER)."""
    server_cert: Path | None = None
    """The server's certificate (PEM or DER): the one it must present."""
    user: str | None = None
    """A user name, sent with ``password`` when given."""
    password: str | None = None
    """The user's password."""

    def check(self) -> None:
        """Fail in one line before connecting when the options cannot work.

        Raises:
            LiveError: Missing or unreadable certificate files, a password without a user.
        """
        if self.password is not None and not self.user:
            raise LiveError("--password needs --user")
        if self.insecure:
            return
        named = {"--cert": self.cert, "--key": self.key, "--server-cert": self.server_cert}
        missing = [k for k, v in named.items() if v is None]
        if missing:
            raise LiveError(
                f"a secured connection (Basic256Sha256, Sign & Encrypt) needs {', '.join(missing)};"
                " pass --insecure for a localhost demo without security"
            )
        for option, path in named.items():
            if path is not None and not Path(path).is_file():
                raise LiveError(f"{option} {path}: no such file")


@dataclass(frozen=True)
class Reading:
    """One node's value as read: value (None when absent), status and source timestamp."""

    value: Any
    good: bool
    status: str
    source_time: datetime | None


def one_line(err: BaseException) -> str:
    """A one-line description of a connection or protocol error."""
    from asyncua import ua

    if isinstance(err, ua.UaStatusCodeError):
        code = getattr(err, "code", None)
        name = ua.StatusCode(code).name if isinstance(code, int) else type(err).__name__
        return name
    if isinstance(err, ConnectionRefusedError):
        return "connection refused"
    if isinstance(err, asyncio.TimeoutError | TimeoutError):
        return "no answer (timed out)"
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    text = (str(err).strip().splitlines() or [""])[0]
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


_REFUSALS = {
    "BadSecurityPolicyRejected": "it does not accept this security policy (secured, or --insecure?)",
    "BadSecurityChecksFailed": "its security checks failed (an untrusted certificate?)",
    "BadCertificateUntrusted": "it does not trust the client certificate",
    "BadCertificateInvalid": "it finds the client certificate invalid",
    "BadIdentityTokenInvalid": "it wants a user name and password (--user, --password)",
    "BadIdentityTokenRejected": "it rejected the user name or password (--user, --password)",
    "BadUserAccessDenied": "it rejected the user name or password (--user, --password)",
}


async def connect(endpoint: str, security: ClientSecurity, *, timeout: float = 4.0) -> Wire:
    """A connected :class:`Wire` to ``endpoint``.

    Raises:
        LiveError: Unreachable, refused (security, certificate, password) or not OPC UA.
    """
    from asyncua import Client, ua
    from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

    from hoflon_cli.live.security import certificate_uri

    if not endpoint.startswith("opc.tcp://"):
        raise LiveError(f"endpoint {endpoint!r} is not an opc.tcp://HOST:PORT/PATH address")
    security.check()
    client = Client(endpoint, timeout=timeout)
    client.name = client.description = "hoflon serve"
    try:
        if not security.insecure:
            assert security.cert and security.key and security.server_cert
            uri = certificate_uri(Path(security.cert))
            if uri:
                client.application_uri = uri
            await client.set_security(
                SecurityPolicyBasic256Sha256,
                str(security.cert),
                str(security.key),
                server_certificate=str(security.server_cert),
                mode=ua.MessageSecurityMode.SignAndEncrypt,
            )
        if security.user:
            client.set_user(security.user)
            client.set_password(security.password or "")
        await asyncio.wait_for(client.connect(), timeout=timeout + 1.0)
    except ua.UaStatusCodeError as err:
        name = one_line(err)
        why = _REFUSALS.get(name, f"it answered {name}")
        raise LiveError(f"the server at {endpoint} refused the connection: {why}") from None
    except (OSError, asyncio.TimeoutError, TimeoutError) as err:
        raise LiveError(f"cannot reach {endpoint}: {one_line(err)}") from None
    except ua.UaError as err:
        if "No matching endpoints" in str(err):  # asyncua checks the offer before it asks
            want = "no security" if security.insecure else "Basic256Sha256 with Sign & Encrypt"
            raise LiveError(
                f"the server at {endpoint} refused the connection: it offers no endpoint with "
                f"{want}"
            ) from None
        raise LiveError(f"cannot connect to {endpoint}: {one_line(err)}") from None
    except (ValueError, TypeError) as err:  # a certificate or key file that does not parse
        raise LiveError(f"cannot use the certificate or key: {one_line(err)}") from None
    except Exception as err:  # noqa: BLE001 - asyncua raises plain errors on refused handshakes
        raise LiveError(f"cannot connect to {endpoint}: {one_line(err)}") from None
    return Wire(client, endpoint)


class Wire:
    """A connected client: batched reads and writes of node ids (strings)."""

    def __init__(self, client: Any, endpoint: str) -> None:
        self.client = client
        self.endpoint = endpoint
        self._ids: dict[str, Any] = {}
        self.types: dict[str, Any] = {}

    def _node_ids(self, nodes: list[str]) -> list[Any]:
        from asyncua import ua

        out = []
        for text in nodes:
            if text not in self._ids:
                try:
                    self._ids[text] = ua.NodeId.from_string(text)
                except Exception as err:  # noqa: BLE001 - asyncua raises several kinds
                    raise LiveError(f"node id {text!r} does not parse: {one_line(err)}") from None
            out.append(self._ids[text])
        return out

    async def read(self, nodes: list[str]) -> list[Reading]:
        """One batched read of the values of ``nodes``.

        Raises:
            WireError: The connection failed.
        """
        from asyncua import ua

        ids = self._node_ids(nodes)
        try:
            values = await self.client.uaclient.read_attributes(ids, ua.AttributeIds.Value)
        except (OSError, asyncio.TimeoutError, TimeoutError, ua.UaError) as err:
            raise WireError(one_line(err)) from None
        except Exception as err:  # noqa: BLE001 - a closed transport raises assorted errors
            raise WireError(one_line(err)) from None
        out = []
        for dv in values:
            status = dv.StatusCode if dv.StatusCode is not None else ua.StatusCode(0)
            value = dv.Value.Value if dv.Value is not None else None
            out.append(Reading(value, status.is_good(), status.name, dv.SourceTimestamp))
        return out

    async def write(self, nodes: list[str], values: list[Any]) -> list[str]:
        """One batched write of ``values`` to ``nodes`` (typed by :meth:`resolve_types`).

        Returns:
            The status name of each write ("Good" when it took).

        Raises:
            WireError: The connection failed.
        """
        from asyncua import ua

        ids = self._node_ids(nodes)
        dvs = [
            ua.DataValue(ua.Variant(_cast(v, self.types.get(n)), self.types.get(n)))
            for n, v in zip(nodes, values, strict=True)
        ]
        try:
            results = await self.client.uaclient.write_attributes(ids, dvs, ua.AttributeIds.Value)
        except Exception as err:  # noqa: BLE001 - see read()
            raise WireError(one_line(err)) from None
        return [r.name for r in results]

    async def check_nodes(self, named: dict[str, str]) -> None:
        """Every node of ``named`` (node -> what it is) exists; remember the write types.

        Raises:
            LiveError: A node is missing on the server.
            WireError: The connection failed.
        """
        from asyncua import ua

        nodes = list(named)
        ids = self._node_ids(nodes)
        try:
            types = await self.client.uaclient.read_attributes(ids, ua.AttributeIds.DataType)
        except Exception as err:  # noqa: BLE001 - see read()
            raise WireError(one_line(err)) from None
        for node, dv in zip(nodes, types, strict=True):
            status = dv.StatusCode
            if status is not None and not status.is_good():
                raise LiveError(
                    f"node {node} ({named[node]}) is not on the server at {self.endpoint} "
                    f"({status.name})"
                )
            datatype = dv.Value.Value if dv.Value is not None else None
            with contextlib.suppress(Exception):
                self.types[node] = ua.datatype_to_varianttype(datatype)

    async def units(self, nodes: list[str]) -> dict[str, str]:
        """The EngineeringUnits each node publishes (nodes without that property are left out)."""
        out: dict[str, str] = {}
        for node in nodes:
            try:
                child = await self.client.get_node(node).get_child("0:EngineeringUnits")
                info = await child.read_value()
            except Exception:  # noqa: BLE001 - the property is optional in OPC UA
                continue
            text = getattr(getattr(info, "DisplayName", None), "Text", None)
            if text:
                out[node] = str(text)
        return out

    async def close(self) -> None:
        """Disconnect (quietly: the connection may be gone already)."""
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.client.disconnect(), timeout=2.0)


def _cast(value: Any, kind: Any) -> Any:
    """``value`` as the Python type the node's data type needs (a DCS may use Float or Int32)."""
    from asyncua import ua

    if kind in (ua.VariantType.Double, ua.VariantType.Float):
        return float(value)
    if kind in (
        ua.VariantType.Int16, ua.VariantType.Int32, ua.VariantType.Int64,
        ua.VariantType.UInt16, ua.VariantType.UInt32, ua.VariantType.UInt64,
    ):  # fmt: skip
        return int(value)
    if kind is ua.VariantType.Boolean:
        return bool(value)
    if kind is ua.VariantType.String:
        return str(value)
    return value

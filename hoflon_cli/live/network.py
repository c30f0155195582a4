"""A TCP relay in front of the virtual plant's OPC UA server: the network faults live here.

The virtual plant's server listens on a private port; clients connect to the relay's public
port, and the relay copies bytes both ways. Because it sits on the wire and not in the OPC UA
stack, it can do to any client what a real network does — without knowing anything about OPC UA
or its security (Sign & Encrypt passes through untouched):

* :meth:`Relay.drop`: close every connection now (the server stays up; a client may reconnect);
* :meth:`Relay.outage`: refuse connections for some seconds, as a killed or rebooting server;
* :attr:`Relay.delay`: hold every chunk the server sends for that many seconds (a slow network).

Everything listens on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import contextlib

__all__ = ["Relay"]

_CHUNK = 65536


class Relay:
    """Forward ``host:port`` to ``host:target_port`` (module docstring).

    Args:
        target_port: The OPC UA server's private port.
        port: The public port (0: a free one, known after :meth:`start`).
        host: The address both listen on.
    """

    def __init__(self, target_port: int, port: int = 0, host: str = "127.0.0.1") -> None:
        self.host, self.port, self.target_port = host, port, target_port
        self.delay = 0.0
        self._server: asyncio.base_events.Server | None = None
        self._links: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self.connections = 0

    async def start(self) -> int:
        """Listen; returns the public port."""
        self._server = await asyncio.start_server(
            self._accept, self.host, self.port, reuse_address=True
        )
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    def drop(self) -> None:
        """Close every open connection (both ends)."""
        for writer in list(self._links):
            with contextlib.suppress(Exception):
                writer.transport.abort()
        self._links.clear()

    async def outage(self, seconds: float) -> None:
        """Stop listening and drop everything for ``seconds``, then listen again."""
        await self._close_listener()
        self.drop()
        await asyncio.sleep(seconds)
        await self.start()

    async def stop(self) -> None:
        """Close the listener and every connection."""
        await self._close_listener()
        self.drop()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(BaseException):
                await task

    async def _close_listener(self) -> None:
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), timeout=1.0)
            self._server = None

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(self.host, self.target_port)
        except OSError:
            writer.transport.abort()
            return
        self.connections += 1
        self._links.update((writer, up_writer))
        tasks = [
            asyncio.create_task(self._pipe(reader, up_writer, slow=False)),
            asyncio.create_task(self._pipe(up_reader, writer, slow=True)),
        ]
        self._tasks.update(tasks)
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in tasks:
            task.cancel()
        for end in (writer, up_writer):
            with contextlib.suppress(Exception):
                end.transport.abort()
            self._links.discard(end)
        self._tasks.difference_update(tasks)

    async def _pipe(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, *, slow: bool
    ) -> None:
        with contextlib.suppress(Exception):
            while True:
                data = await reader.read(_CHUNK)
                if not data:
                    break
                if slow and self.delay > 0:
                    await asyncio.sleep(self.delay)
                writer.write(data)
                await writer.drain()

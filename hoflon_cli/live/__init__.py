"""Going live: HOFLON behind its safety supervisor, talking OPC UA to a plant.

Modules:

* :mod:`~hoflon_cli.live.tagmap`: the tag map (TOML) from a plant's signals to OPC UA node ids,
  physical units and bounds, the trigger/heartbeat/enable/status tags and the supervisor's
  settings; checked against the plant's definition.
* :mod:`~hoflon_cli.live.opcua`: the client side of the wire (security, connecting, one batched
  read, one batched write, errors in one line).
* :mod:`~hoflon_cli.live.service`: the service loop of ``hoflon serve`` (trigger → read →
  decide → supervise → write), handing every served sample to a sink.
* :mod:`~hoflon_cli.live.virtual`: the virtual plant of ``hoflon plant-server``: a simulator
  episode on an OPC UA server with fault injection (:mod:`~hoflon_cli.live.faults`) behind a
  small TCP relay (:mod:`~hoflon_cli.live.network`) that can drop, refuse or slow connections.

The package sits below ``jobs`` and above ``evaluate``; like every layer below the jobs it never
touches the store: the serve job gives the service a sink that logs each sample. ``asyncua`` is
imported inside the functions that need it, so ``hoflon --help`` stays fast.
"""

from hoflon_cli.errors import HoflonError

__all__ = ["LiveError"]


class LiveError(HoflonError):
    """A live-service problem the user can act on (tag map, endpoint, security, server nodes)."""

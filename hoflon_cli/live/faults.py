"""Faults the virtual plant injects on request, and their one-line grammar.

``KIND[:ARG][@STEP][+STEPS]``:

=============  ==========================================================  =================
kind           what the plant does                                         ARG
=============  ==========================================================  =================
``nan``        publishes NaN for the signal                                 signal
``bad``        marks the signal Bad (``BadSensorFailure``; no value)        signal
``oob``        publishes a value far outside the tag map's bounds           signal
``stale``      stops updating the signal (value and source timestamp)       signal
``frozen``     keeps the signal's value, refreshing its timestamp           signal
``heartbeat``  stops counting its heartbeat                                 —
``disable``    the operator's enable switch goes to false                   —
``drop``       drops every client connection (once)                         —
``kill``       refuses connections for ARG seconds, like a killed server    seconds (2)
``slow``       holds every answer for ARG seconds                           seconds (0.5)
=============  ==========================================================  =================

``@STEP`` is the step it starts at (default: the next step), ``+STEPS`` how many steps it lasts
(default 1; ``drop`` and ``kill`` happen once). Examples: ``nan:T@20+3``, ``slow:0.3@50+2``,
``kill:5@100``. Tests schedule faults with ``hoflon plant-server --fault``; a person can also
write the same text into the plant's ``faults.command`` node (``clear`` ends them all).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hoflon_cli.live import LiveError

__all__ = ["Fault", "FAULT_KINDS", "SIGNAL_FAULTS", "parse_fault"]

SIGNAL_FAULTS = ("nan", "bad", "oob", "stale", "frozen")
"""Faults of one published measurement."""
FAULT_KINDS = (*SIGNAL_FAULTS, "heartbeat", "disable", "drop", "kill", "slow")
"""Every fault the virtual plant can inject."""
_DEFAULT_SECONDS = {"kill": 2.0, "slow": 0.5}
_GRAMMAR = re.compile(r"^([a-z]+)(?::([^@+]+))?(?:@(\d+))?(?:\+(\d+))?$")


@dataclass(frozen=True)
class Fault:
    """One injected fault (module docstring)."""

    kind: str
    signal: str = ""
    """The measurement concerned (signal faults)."""
    start: int | None = None
    """First step it applies to (None: the next step)."""
    steps: int = 1
    """Steps it lasts."""
    seconds: float = 0.0
    """``kill``: outage length; ``slow``: delay of every answer."""

    def active(self, step: int) -> bool:
        """Whether the fault applies while step ``step`` is published."""
        start = 0 if self.start is None else self.start
        return start <= step < start + self.steps

    def __str__(self) -> str:
        arg = self.signal or (f"{self.seconds:g}" if self.kind in _DEFAULT_SECONDS else "")
        at = "" if self.start is None else f"@{self.start}"
        return f"{self.kind}{':' + arg if arg else ''}{at}+{self.steps}"


def parse_fault(text: str, signals: tuple[str, ...] = (), *, next_step: int = 0) -> Fault:
    """A :class:`Fault` from its text; a missing ``@STEP`` means ``next_step``.

    Raises:
        LiveError: Unknown kind or signal, or a malformed text.
    """
    match = _GRAMMAR.match(text.strip())
    if match is None:
        raise LiveError(f"fault {text!r}: expected KIND[:ARG][@STEP][+STEPS], e.g. nan:T@20+3")
    kind, arg, start, steps = match.groups()
    if kind not in FAULT_KINDS:
        raise LiveError(f"fault {text!r}: unknown kind '{kind}' (known: {', '.join(FAULT_KINDS)})")
    signal, seconds = "", 0.0
    if kind in SIGNAL_FAULTS:
        if not arg or (signals and arg not in signals):
            raise LiveError(
                f"fault {text!r}: name a measured signal, one of {', '.join(signals) or '-'}"
            )
        signal = arg
    elif kind in _DEFAULT_SECONDS:
        try:
            seconds = float(arg) if arg else _DEFAULT_SECONDS[kind]
        except ValueError:
            raise LiveError(f"fault {text!r}: '{arg}' is not a number of seconds") from None
        if not seconds >= 0:
            raise LiveError(f"fault {text!r}: the seconds must be >= 0")
    elif arg:
        raise LiveError(f"fault {text!r}: '{kind}' takes no argument")
    count = int(steps) if steps else 1
    if count < 1:
        raise LiveError(f"fault {text!r}: +STEPS must be at least 1")
    return Fault(kind, signal, int(start) if start else next_step, count, seconds)

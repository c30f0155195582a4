"""Functions compiled by numba at their first call, so that importing a module stays cheap.

numba is imported only when a kernel first runs (``hoflon --help`` and the paths that never run
a kernel do not pay for it); the machine code is cached on disk when the package folder is
writable, so a later process loads it instead of compiling it again.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["compiled"]


class _Compiled:
    def __init__(self, function: Callable[..., Any], options: dict[str, Any]) -> None:
        self.function = function
        self.options = options
        self.compiled: Any = None

    def __call__(self, *args: Any) -> Any:
        if self.compiled is None:
            import numba

            self.compiled = numba.njit(cache=True, nogil=True, **self.options)(self.function)
        return self.compiled(*args)


def compiled(function: Callable[..., Any] | None = None, **options: Any) -> Any:
    """``function`` compiled by ``numba.njit(cache=True, nogil=True, **options)`` at its first call.

    Used bare (``@compiled``) or with numba options (``@compiled(error_model="numpy")``: a float
    division by zero gives inf or NaN, as in NumPy, instead of raising).
    """
    if function is None:
        return lambda f: _Compiled(f, options)
    return _Compiled(function, options)

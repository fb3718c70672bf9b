"""Compiled loops: numba with this project's rules in one place (docs/developing.md, "Compiled loops").

Only the modules that define a compiled loop import this, so nothing else loads numba.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

F64, I64, VOID = numba.float64, numba.int64, numba.void
Tuple = numba.types.Tuple
VEC = numba.float64[::1]  # a contiguous float vector
VEC_READONLY = numba.types.Array(numba.float64, 1, "C", readonly=True)
MAT = numba.float64[:, ::1]  # a C-contiguous float matrix
MAT_ANY = numba.float64[:, :]  # a float matrix of any layout
MAT_READONLY = numba.types.Array(numba.float64, 2, "C", readonly=True)
IVEC = numba.int64[::1]


def compiled(signature: Any, **options: Any) -> Callable[[Callable], Callable]:
    """``numba.njit`` the project's way: an explicit ``signature``, so the loop is compiled when
    its module is imported and never inside a running loop (a call with other types fails at
    once instead of compiling anew); cached beside the source (only the first import after an
    edit pays ~0.3 s); the GIL released; no fast-math, so every float operation is the one
    written and the plain expression it replaces stays its bitwise reference."""
    return numba.njit(signature, cache=True, nogil=True, **options)

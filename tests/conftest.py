"""Test-wide settings."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread():
    """One BLAS thread: on a 2-core shared machine OpenBLAS threads slow small solves 10–100×."""
    with threadpool_limits(limits=1):
        yield

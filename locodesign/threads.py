"""One BLAS thread for locodesign's arithmetic.

The matrices here are small (4 x 4 for the paper, a few hundred rows for a long train or
an MPC horizon): a second BLAS thread only adds hand-offs, and on a busy machine two
threads fighting for the cores make a 3 x 3 Riccati solve take 15 ms instead of 0.1 ms
(docs/performance.md).  One thread also makes the arithmetic the same in this process,
in local workers and on a Dask cluster (a BLAS call may sum in another order with another
thread count).  The controller is found once per process (7 us per call after that).
"""

from __future__ import annotations

from functools import wraps

_CONTROLLER = None


def _controller():
    global _CONTROLLER
    if _CONTROLLER is None:
        # The controller sees the BLAS libraries loaded when it is made: load every one first
        # (numpy's, scipy's and slycot's OpenBLAS are three copies).
        from importlib import import_module

        from threadpoolctl import ThreadpoolController

        for module in ("numpy.linalg", "scipy.linalg", "slycot"):
            try:
                import_module(module)
            except ImportError:   # slycot is python-control's optional accelerator
                pass
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def one_blas_thread(fn):
    """``fn`` run with one BLAS thread (the caller's setting is restored afterwards)."""

    @wraps(fn)
    def wrapper(*args, **kwargs):
        with _controller().limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper

"""How many threads BLAS may use while the adjustment works (through threadpoolctl).

A BLAS library (OpenBLAS, MKL, BLIS) starts one thread per core. The products of an
adjustment are many small ones (a 16-column Jacobian block per image) and a few of
the size of the reduced normals (Marshall 1989 eq. 4.11, n1 camera unknowns against
3 n2 point unknowns). On a 2-core machine shared with other work a second thread
cost more in waiting than it saved at every size measured with
``bench/bench_adjust.py --threads 1,2`` (2,000 points; two threads took 7.7 times as
long at 153 unknowns in the reduced normals, 1.75 at 903, 1.05 at 1,203, 1.25 at
1,803), so below ``SIZE_FOR_MORE_THREADS`` unknowns the solver holds BLAS to one
thread and above it leaves BLAS as it is.

``set_threads(n)`` is the command line's ``--threads N``: exactly n threads for every
adjustment of the process, whatever its size (None: the rule above). Dask's worker
processes start with one BLAS thread each (distributed's own setting), which the rule
never raises.
"""

from __future__ import annotations

import contextlib

from .errors import InputError

SIZE_FOR_MORE_THREADS = 2000  # unknowns in the reduced normals from which BLAS keeps its threads

_threads: int | None = None   # --threads of the running command
_process_limit = None         # the threadpoolctl limit --threads put on the whole process


def set_threads(n: int | None) -> None:
    """The command line's ``--threads``: n BLAS threads for the whole process and every
    adjustment in it (None: the original setting back, and one thread for small
    problems)."""
    global _threads, _process_limit
    if n is not None and n < 1:
        raise InputError(f"--threads must be at least 1, got {n}")
    if _process_limit is not None:  # an earlier in-process run's limit must not linger
        _process_limit.restore_original_limits()
        _process_limit = None
    _threads = n
    if n is not None:
        threadpool_limits = _threadpool_limits()
        if threadpool_limits is None:
            raise InputError("--threads needs the package threadpoolctl (pip install threadpoolctl)")
        _process_limit = threadpool_limits(limits=n, user_api="blas")


def _threadpool_limits():
    """threadpoolctl's ``threadpool_limits``, None where the package is missing (the
    solver then leaves BLAS as it is)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return None
    return threadpool_limits


def threads_for(n_reduced: int) -> int | None:
    """The BLAS threads for reduced normals of ``n_reduced`` unknowns: ``--threads``
    where given, else 1 below ``SIZE_FOR_MORE_THREADS``, else None (BLAS as it is)."""
    if _threads is not None:
        return _threads
    return 1 if n_reduced < SIZE_FOR_MORE_THREADS else None


@contextlib.contextmanager
def blas_threads(n_reduced: int):
    """Hold BLAS to :func:`threads_for` ``(n_reduced)`` threads inside the block."""
    n = threads_for(n_reduced)
    threadpool_limits = _threadpool_limits() if n is not None else None
    if threadpool_limits is None:
        yield None
        return
    with threadpool_limits(limits=n, user_api="blas"):
        yield n

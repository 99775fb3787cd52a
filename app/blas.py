"""One BLAS thread per process, set where a process starts (the CLI's ``main``, the worker initialiser).

The engines' matrices are small and the service runs one worker process per core: BLAS
threads on top of them only compete for the cores, and a multi-threaded factorisation of a
small matrix has a long tail of slow calls on a busy machine. It is a call, not an import side effect: importing ``app.cli`` or
``app.worker`` changes nothing; a library user of ``engine`` keeps the BLAS as configured.
"""

from __future__ import annotations

import os

VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread() -> bool:
    """Limit this process (and the processes it starts) to one BLAS / OpenMP thread, unless told otherwise.

    "Told otherwise": any of :data:`VARIABLES` set in the environment; then nothing changes.
    The variables are set for the libraries not loaded yet and for child processes (spawned
    workers inherit them); threadpoolctl limits the libraries already loaded.

    Returns:
        Whether the limit was applied (False: the environment names a thread count).
    """
    if any(v in os.environ for v in VARIABLES):
        return False
    for v in VARIABLES:
        os.environ[v] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    return True

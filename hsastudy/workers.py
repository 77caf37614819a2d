"""Worker processes that never outlive their parent (analysis, the synthetic study), and one BLAS
thread per process.

`worker_pool(n)` is a ProcessPoolExecutor whose workers end when their parent dies, so killing
`hsastudy analyze` or `hsastudy demo` with kill -9 leaves no orphans flying trials or decoding
logs: on Linux the kernel sends each worker SIGTERM the moment the parent dies (prctl
PR_SET_PDEATHSIG; a trial in flight is then aborted and its log closed, as for Ctrl-C), and a
watchdog thread ends the worker shortly after (an idle worker would otherwise wait forever on
its siblings' copy of the task pipe).

Why a process pool here and Dask in `batch.executor`, two executors: this pool's work reads and
writes the study's own files (a participant's logs and manifest, the analysis cache), which
exist only on this machine and hold personal data, so it never leaves the machine and must stop
when the command stops; the batch's tasks are pure functions of seeds (whole synthetic studies)
that may run on a cluster, survive a lost worker and resume from kept results. Dask's local
cluster would do the first job too, but at the price of its start-up (a TLS scheduler, seconds)
on every `analyze` and `demo`, and of workers that outlive a killed parent unless nannied.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

PR_SET_PDEATHSIG = 1


WATCH_S = 0.5  # how often the watchdog looks for its parent
GRACE_S = 2.0  # time for an interrupted trial to close its log before the worker ends


def end_with_parent(parent_pid: int) -> None:
    """In a worker (a pool initializer): arm the parent-death signal and start the watchdog."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before any of it was armed
        os._exit(1)
    threading.Thread(target=_watch, args=(parent_pid,), daemon=True).start()


def _watch(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCH_S)
    time.sleep(GRACE_S)
    os._exit(1)


def worker_pool(max_workers: int | None = None) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers, initializer=end_with_parent, initargs=(os.getpid(),))


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's BLAS (OpenBLAS) on one thread inside the block. Our matrices are small (a few
    hundred rows at most) and our parallel work is processes: with the other core busy, its
    second thread made a 170 x 170 inverse and product 20x slower on this 2-core machine
    (180 ms against 8.8 ms, measured with threadpoolctl, load 11)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"):
        yield

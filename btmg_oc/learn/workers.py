"""Worker processes: those of a campaign (one BO study each) and those that run a study's
concurrent trials (one episode each). Both take one BLAS and one torch thread and die with the
process that started them."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from concurrent.futures import Executor, ProcessPoolExecutor
from multiprocessing import get_context

from btmg_oc.tasks.base import Task
from btmg_oc.tasks.registry import TaskRef

# Process-wide by nature: set once by a worker's initialiser, in that worker only.
_PARENT_PID: int | None = None  # the process that started this worker
_EPISODE_TASK: Task | None = None  # an episode worker's task, loaded once


def one_thread_per_worker() -> None:
    """Worker initialiser: one BLAS, one OpenMP and one torch thread per process, so that K
    workers on K cores do not oversubscribe them (the GP sampler's torch would use every core
    each). OMP_NUM_THREADS counts only where the OpenMP runtime is not loaded yet (as in a
    new worker): with a second OpenMP thread, a process that runs GP asks and Drake episodes
    was seen to keep it busy for about 60 % of its run without getting faster (one obstacle
    study: 13.6 s of CPU in 7.3 s of asks), a core that the other workers need."""
    os.environ["OMP_NUM_THREADS"] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # the GP sampler's dependency; without it only BLAS matters
        pass


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def local_worker_init(parent_pid: int) -> None:
    """Initialiser of local worker processes: they die with the process that started them, so
    that a killed campaign leaves none writing to its storage (a rerun would race them). On
    Linux the kernel kills them (PR_SET_PDEATHSIG; it fires when the thread that started the
    worker ends, and the pools are started and waited on in one thread); elsewhere, and for a
    parent already gone when this runs, a worker exits once it finds itself orphaned (checked
    after every trial)."""
    global _PARENT_PID
    _PARENT_PID = parent_pid
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the check after each trial remains
            pass
    exit_if_orphaned()
    one_thread_per_worker()


def exit_if_orphaned(_trial: object = None) -> None:
    if _PARENT_PID is not None and os.getppid() != _PARENT_PID:
        os._exit(1)  # the process that started it is gone; a rerun redoes this worker's open trial


def _episode_worker_init(parent_pid: int, ref: TaskRef) -> None:
    global _EPISODE_TASK
    local_worker_init(parent_pid)
    _EPISODE_TASK = ref.load()


def worker_task() -> Task:
    """The task of this episode worker (loaded by its initialiser)."""
    if _EPISODE_TASK is None:
        raise RuntimeError("worker_task: called outside an episode worker")
    return _EPISODE_TASK


def episode_pool(ref: TaskRef, workers: int) -> Executor:
    """`workers` local processes that each load the task of `ref` once and then run episodes
    (`submit(fn, ...)` with fn calling `worker_task()`)."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=get_context("spawn"),
        initializer=_episode_worker_init,
        initargs=(os.getpid(), ref),
    )

"""Work shared among workers: the batch's chunks of pairs in forked processes, each its own interpreter, else in threads.

Threads share one interpreter lock: the numpy and Python work between the compiled kernels' calls, about half of a
large batch's time, runs one thread at a time, so that two threads run a batch only ~1.45x faster than one.  Forked
processes run it side by side.  :func:`in_processes` forks a child for every process but the first, which runs in the
caller; each child computes its chunks, sends them back pickled through a pipe and exits (``os._exit``: nothing of the
parent's is flushed or torn down twice).  A child inherits the parent's memory as it was at the fork (copy on write):
the compiled kernels the caller has loaded beforehand, the knee, the batch's memos.  Its own changes to them stay in
it.  The parent's objects are frozen out of the garbage collector's reach for the fork and the child collects nothing
(a collection would touch, and so copy, every page of a large process's objects).

Forks are used on Linux, in the main thread only (a fork copies only the forking thread: a lock another thread holds
at that moment stays held in the child for ever) and unless ``ACLPLAN_FORK=0``; elsewhere the
chunks run in threads (:func:`in_threads`).  A chunk's numbers do not depend on where it ran.  :func:`share` chooses."""

from __future__ import annotations

import gc
import os
import pickle
import signal
import sys
import threading
import warnings

#: set to 0 to keep the threads (a baseline, and the platforms where a fork is not wanted)
FORK_ENV = "ACLPLAN_FORK"


class WorkerError(RuntimeError):
    """A forked worker ended without sending its chunks back (killed by a signal, say)."""


def available() -> bool:
    """Whether :func:`in_processes` may fork here: Linux (elsewhere the system's libraries are not all safe to use in a
    forked child: macOS's Accelerate, say), this is the main thread and ``ACLPLAN_FORK`` is not 0."""
    return (hasattr(os, "fork") and sys.platform.startswith("linux") and os.environ.get(FORK_ENV, "1").strip() != "0"
            and threading.current_thread() is threading.main_thread())


def _child(work, mine, wfd):
    """In the child: compute the chunks ``mine``, send (True, results) or (False, the exception), exit.  Never returns."""
    try:
        try:
            payload = (True, [work(i) for i in mine])
        except BaseException as exc:  # noqa: BLE001 (the parent re-raises it)
            payload = (False, exc)
        try:
            data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an exception that does not pickle: its type and message
            err = payload[1] if not payload[0] else exc
            data = pickle.dumps((False, WorkerError(f"{type(err).__name__}: {err}")))
        with os.fdopen(wfd, "wb") as out:
            out.write(data)
    finally:
        os._exit(0)


def _collect(pid, rfd):
    """The chunks a child sent, or its exception raised here; the child reaped."""
    with os.fdopen(rfd, "rb") as inp:
        data = inp.read()
    _, status = os.waitpid(pid, 0)
    if not data:
        how = (f"killed by signal {signal.Signals(os.WTERMSIG(status)).name}" if os.WIFSIGNALED(status)
               else f"exit status {os.waitstatus_to_exitcode(status)}")
        raise WorkerError(f"a forked batch worker ended without its results ({how})")
    ok, value = pickle.loads(data)
    if not ok:
        raise value
    return value


def in_threads(work, k: int) -> list:
    """[work(0), ..., work(k - 1)], in threads where k > 1, each keeping its kernels' calls to itself
    (:func:`planner.model.row_kernels.serial`)."""
    from . import row_kernels

    if k <= 1:
        return [work(i) for i in range(k)]

    def one(i):
        with row_kernels.serial():
            return work(i)
    return list(row_kernels.chunk_pool().map(one, range(k)))


def share(work, k: int, workers: int) -> list:
    """[work(0), ..., work(k - 1)] shared among ``workers``: forked processes where :func:`available`, else threads."""
    if k > 1 and workers > 1 and available():
        return in_processes(work, k, workers)
    return in_threads(work, k)


def in_processes(work, k: int, processes: int) -> list:
    """[work(0), ..., work(k - 1)], the chunks dealt round-robin to ``processes`` processes: this one takes chunks 0,
    processes, 2 processes, ...; each forked child the others of its turn.  A child's exception is raised here (after
    every child has ended)."""
    from .row_kernels import serial

    processes = max(1, min(processes, k))
    turns = [list(range(p, k, processes)) for p in range(processes)]
    children, results, failure = [], {}, None
    gc.freeze()  # the parent's objects out of the collector's reach: a child's collections do not copy their pages
    try:
        for p in range(1, processes):
            rfd, wfd = os.pipe()
            with warnings.catch_warnings():  # Python >= 3.12 warns of forks beside threads: the child uses none of them
                warnings.simplefilter("ignore", DeprecationWarning)
                pid = os.fork()
            if pid == 0:  # the child: never back into the caller's code, whatever happens here
                try:
                    gc.disable()  # it lives for its chunks: no collection touches (and so copies) the parent's pages
                    os.close(rfd)
                    with serial():
                        _child(work, turns[p], wfd)
                finally:
                    os._exit(1)
            os.close(wfd)
            children.append((p, pid, rfd))
        gc.unfreeze()
        with serial():
            results[0] = [work(i) for i in turns[0]]
    finally:
        gc.unfreeze()  # (again, where a fork failed before it)
        for p, pid, rfd in children:  # every child collected, even when this process's own chunks failed
            try:
                results[p] = _collect(pid, rfd)
            except BaseException as exc:  # noqa: BLE001 (the first one is raised below)
                failure = failure or exc
    if failure is not None:
        raise failure
    out = [None] * k
    for p, mine in enumerate(turns):
        for i, value in zip(mine, results[p]):
            out[i] = value
    return out

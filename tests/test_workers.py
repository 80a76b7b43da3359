"""The batch's workers (planner.model.workers): chunks in forked processes give the numbers they give in threads, in
their order; a worker's failure is raised in the caller, named; forks only where they are safe."""

import os
import signal
import sys
import threading

import numpy as np
import pytest

from planner.graft.exact import native_insertions
from planner.model import row_kernels, workers

forks = pytest.mark.skipif(not hasattr(os, "fork"), reason="this platform does not fork")
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the batch forks its workers on Linux only")


@pytest.fixture
def fork_pids(monkeypatch):
    """The pids the test's forks make (other tests' children may still run beside them: only these are checked)."""
    pids, real = [], os.fork

    def fork():
        pid = real()
        if pid:
            pids.append(pid)
        return pid
    monkeypatch.setattr(os, "fork", fork)
    return pids


def _reaped(pids, n):
    """n children were forked since the last check, and every one of them has been reaped."""
    assert len(pids) == n
    for pid in pids:
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
    pids.clear()


@forks
def test_chunks_in_processes_come_back_in_order_from_other_processes(fork_pids):
    """7 chunks dealt to 3 processes: each chunk's value in its place; chunks 0, 3, 6 here, the others in two
    children (one each turn), every child reaped; a child's kernels' calls keep to it (serial), and it collects no
    garbage (the parent's objects frozen for the fork, then back)."""
    import gc

    def work(i):
        return i, os.getpid(), getattr(row_kernels._SERIAL, "on", False), np.arange(i + 1.0), gc.isenabled()

    assert gc.isenabled()
    out = workers.in_processes(work, 7, 3)
    assert [o[4] for o in out] == [i % 3 == 0 for i in range(7)]  # a child collects nothing; this process as before
    assert gc.isenabled() and gc.get_freeze_count() == 0  # its objects back in the collector's reach
    assert [o[0] for o in out] == list(range(7))
    pids = [o[1] for o in out]
    assert {pids[i] for i in (0, 3, 6)} == {os.getpid()}
    assert pids[1] == pids[4] and pids[2] == pids[5] and len({pids[0], pids[1], pids[2]}) == 3
    assert all(o[2] for o in out)
    for i, o in enumerate(out):
        np.testing.assert_array_equal(o[3], np.arange(i + 1.0))
    assert set(fork_pids) == {pids[1], pids[2]}
    _reaped(fork_pids, 2)


@forks
def test_a_childs_failure_is_raised_here_by_its_type_and_message(fork_pids):
    def work(i):
        if i == 2:
            raise ValueError(f"chunk {i} failed")
        return i

    with pytest.raises(ValueError, match="chunk 2 failed"):
        workers.in_processes(work, 4, 2)
    _reaped(fork_pids, 1)

    class Odd(Exception):
        def __reduce__(self):
            raise TypeError("no pickling")

    def odd(i):
        if i == 1:
            raise Odd("an odd failure")
        return i

    with pytest.raises(workers.WorkerError, match="Odd: an odd failure"):
        workers.in_processes(odd, 2, 2)
    _reaped(fork_pids, 1)


@forks
def test_a_child_killed_is_a_named_failure_and_this_processs_own_failure_wins(fork_pids):
    def work(i):
        if i == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        return i

    with pytest.raises(workers.WorkerError, match="killed by signal SIGKILL"):
        workers.in_processes(work, 2, 2)
    _reaped(fork_pids, 1)

    def mine(i):
        if i == 0:
            raise KeyError("here")
        return i

    with pytest.raises(KeyError, match="here"):
        workers.in_processes(mine, 3, 3)
    _reaped(fork_pids, 2)


def test_forks_only_in_the_main_thread_and_unless_switched_off(monkeypatch):
    seen = {}
    monkeypatch.delenv(workers.FORK_ENV, raising=False)
    assert workers.available() == (hasattr(os, "fork") and sys.platform.startswith("linux"))
    t = threading.Thread(target=lambda: seen.setdefault("thread", workers.available()))
    t.start()
    t.join()
    assert seen["thread"] is False
    monkeypatch.setenv(workers.FORK_ENV, "0")
    assert not workers.available()
    calls = []
    monkeypatch.setattr(workers, "in_processes", lambda *a: calls.append(a))
    assert workers.share(lambda i: i * i, 3, 2) == [0, 1, 4] and not calls  # threads


@linux
def test_a_batch_in_forked_workers_equals_the_batch_in_threads(sancisi, monkeypatch, fork_pids):
    """The same pairs (one of which fails) in 3 forked workers and in 3 threads: the same numbers to the last bit, the
    same failures; the forked run did fork, after making the kernels its workers share."""
    from planner.graft import compliant_batch as cb
    from planner.graft.compliant_batch import CompliantBatch

    batch = CompliantBatch(sancisi, np.radians([0.0, 45.0, 90.0]), np.radians(30.0))
    t, f = native_insertions(sancisi)
    rng = np.random.default_rng(11)
    tt, ff = t + rng.uniform(-2e-3, 2e-3, (7, 3)), f + rng.uniform(-2e-3, 2e-3, (7, 3))
    tt[3] = f  # no graft of positive slack length there
    monkeypatch.setattr(cb, "MIN_THREAD_PAIRS", 2)
    monkeypatch.setattr(row_kernels, "THREADS", 3)
    monkeypatch.setenv(workers.FORK_ENV, "0")
    threads = batch.solve(tt, ff, 171e3, 90.0, np.array([0.0, 0.0, 1e-4, 0.0, 0.02, 0.0, 0.0]))
    monkeypatch.delenv(workers.FORK_ENV)
    calls, warmed, real = [], [], workers.in_processes
    monkeypatch.setattr(workers, "in_processes", lambda work, k, p: calls.append((k, p)) or real(work, k, p))
    real_warm = CompliantBatch.warm
    monkeypatch.setattr(CompliantBatch, "warm", lambda self, *a: warmed.append(len(calls)) or real_warm(self, *a))
    forked = batch.solve(tt, ff, 171e3, 90.0, np.array([0.0, 0.0, 1e-4, 0.0, 0.02, 0.0, 0.0]))
    assert calls == [(3, 3)] and warmed == [0]
    assert forked.ok.tolist() == threads.ok.tolist() and not forked.ok[3] and forked.ok.sum() == 6
    for name in ("graft_force", "att", "slack_length", "fixation_length", "reason", "states"):
        np.testing.assert_array_equal(getattr(forked, name), getattr(threads, name))
    _reaped(fork_pids, 2)

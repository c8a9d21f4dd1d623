"""The fit's parallel restarts (``periodic_ds.fit._parallel``): order, early stop, errors, warnings, dead children."""

import os
import re
import threading
import time
import warnings

import pytest
import torch

from periodic_ds.fit._parallel import effective_jobs, first_accepted

forks = pytest.mark.skipif(effective_jobs(2, 2) < 2, reason="needs two cores and the fork start method (Linux)")


def _square(k):
    return k * k, os.getpid()


@pytest.mark.parametrize("n_jobs", [1, 2, 3])
def test_results_in_order_up_to_the_first_accepted(n_jobs):
    out = first_accepted(_square, 6, n_jobs, lambda r: r[0] >= 9)
    assert [r[0] for r in out] == [0, 1, 4, 9]  # whatever ran beyond the accepted one is dropped
    out = first_accepted(_square, 4, n_jobs, lambda r: False)
    assert [r[0] for r in out] == [0, 1, 4, 9]  # none accepted: all of them


@forks
def test_candidates_run_in_child_processes():
    out = first_accepted(_square, 4, 2, lambda r: False)
    pids = [r[1] for r in out]
    assert os.getpid() not in pids and len(set(pids)) == 4  # one forked child each


def _tensor_result(k):
    return torch.full((50, 50), float(k)), os.getpid()


@forks
def test_a_child_s_tensors_reach_the_parent():
    """Tensors come back by value: the pipe's default pickler sends them as file descriptors that die with the
    child, and the parent would then recompute every candidate itself (the same results, twice the time)."""
    out = first_accepted(_tensor_result, 3, 2, lambda r: False)
    assert [float(t[7, 7]) for t, _ in out] == [0.0, 1.0, 2.0]
    assert os.getpid() not in [pid for _, pid in out]  # computed in the children, not again here


def _waits_for_candidate_2(k, marker):
    if k == 2:
        marker.touch()
        return k, True
    if k == 0:  # still running: candidate 2 can only start if candidate 1's core is handed on
        deadline = time.monotonic() + 60.0
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        return k, marker.exists()
    return k, True


@forks
def test_a_free_core_takes_the_next_candidate_at_once(tmp_path):
    """Candidate 2 starts when candidate 1 finishes, while candidate 0 is still running."""
    marker = tmp_path / "candidate 2 started"
    out = first_accepted(lambda k: _waits_for_candidate_2(k, marker), 3, 2, lambda r: False)
    assert [k for k, _ in out] == [0, 1, 2] and out[0][1]


def _warns_then(k):
    warnings.warn(f"candidate {k} says so", RuntimeWarning, stacklevel=2)
    if k == 1:
        raise ValueError("candidate 1 failed")
    return k


@forks
def test_a_child_s_warnings_and_errors_reach_the_caller():
    with pytest.warns(RuntimeWarning, match="candidate 0 says so"):
        assert first_accepted(_warns_then, 2, 2, lambda r: True) == [0]  # child 1 stopped, never read
    with pytest.warns(RuntimeWarning, match=r"candidate \d says so") as caught, \
            pytest.raises(ValueError, match="candidate 1 failed"):
        first_accepted(_warns_then, 2, 2, lambda r: False)
    assert [str(w.message) for w in caught] == ["candidate 0 says so", "candidate 1 says so"]  # in order


def _dies_in_a_child(k, parent=os.getpid()):
    if os.getpid() != parent:
        os._exit(3)  # a child killed without an answer
    return k


@forks
def test_a_candidate_whose_child_died_is_computed_here():
    assert first_accepted(_dies_in_a_child, 3, 2, lambda r: False) == [0, 1, 2]


def test_effective_jobs_is_bounded_by_the_cores_and_the_candidates():
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    assert effective_jobs(1, 5) == 1 and effective_jobs(8, 1) == 1
    assert 1 <= effective_jobs(-1, 5) <= min(cores, 5) and effective_jobs(64, 5) <= cores


def test_no_fork_beside_other_threads():
    seen = []
    worker = threading.Thread(target=lambda: seen.append(effective_jobs(2, 2)))
    worker.start()
    worker.join()
    assert seen == [1]  # off the main thread: one process
    stop = threading.Event()
    busy = threading.Thread(target=stop.wait)
    busy.start()
    try:
        assert effective_jobs(2, 2) == 1  # another thread running: one process
    finally:
        stop.set()
        busy.join()


def _talks(k):
    import sys

    for pct in (10, 50, 90):  # a progress bar redrawing its line, as tqdm does
        sys.stderr.write(f"\rtraining {k}: {pct}%")
        sys.stderr.flush()
        time.sleep(0.25)
    sys.stderr.write("\r" + " " * 20 + "\r")  # cleared (a bar with leave=False)
    for part in (f"candidate {k} says ", "hello\n"):  # one message written in two parts
        sys.stderr.write(part)
        time.sleep(0.05)
    return k


@forks
def test_a_child_s_console_output_is_shown_here_line_by_line(capsys):
    """Two children's bars and messages reach the parent's stderr: each message whole on its own line, never
    mixed with the other child's text on one line, and each child's bar shown (as the parent's status line)."""
    assert first_accepted(_talks, 2, 2, lambda r: False) == [0, 1]
    err = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", capsys.readouterr().err)  # the status lines' cursor moves
    lines = [seg.strip() for line in err.split("\n") for seg in [line.rsplit("\r", 1)[-1]] if seg.strip()]
    assert sorted(line for line in lines if "says" in line) == ["candidate 0 says hello", "candidate 1 says hello"]
    assert "training 0: " in err and "training 1: " in err  # both children's progress, not only the first's
    for line in err.split("\n"):  # no line holds both children's messages
        assert not ("candidate 0" in line and "candidate 1" in line), line


def _draws_a_bar(k):
    from tqdm.auto import tqdm as auto

    for _ in auto(range(3), desc=f"child {k}", leave=False):  # tqdm.auto's class, with the lock it had at the fork
        pass
    return k


@forks
def test_a_child_draws_its_bar_although_the_parent_held_tqdm_s_lock_at_the_fork():
    """tqdm.auto's class keeps its own lock once it has drawn a bar; a child forked while that lock is held
    (here by the parent itself; in a fit, by tqdm's monitor thread) must not wait on it forever."""
    import signal

    from tqdm.auto import tqdm as auto

    auto(total=1, leave=False).close()  # the parent has drawn a tqdm.auto bar: the class has its lock

    def too_long(*_):
        raise TimeoutError("a child waited on the lock it inherited")

    previous = signal.signal(signal.SIGALRM, too_long)
    signal.alarm(60)
    try:
        with auto.get_lock():
            assert first_accepted(_draws_a_bar, 2, 2, lambda r: False) == [0, 1]
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)

"""The fit's restarts on several cores: candidates in order, ``n_jobs`` at a time, until one is accepted.

:func:`first_accepted` runs ``make(k)`` for ``k = 0, 1, …`` in batches of
``n_jobs``: the first of a batch in this process, the others in forked child
processes, and reads the results in order.  The first result that
``accept`` takes ends the search, and the children still running are
stopped.  Each candidate draws its own seed beforehand, so the results, and
which one is kept, are those of the sequential loop (``n_jobs=1``); only the
wall time changes (docs/design.md, section 2.7).

Forked children inherit the parent's state, so ``make`` is neither pickled
nor re-imported, and a script without an ``if __name__ == "__main__"``
guard is safe.  The start method ``fork`` exists on Linux only; elsewhere,
and where a child dies without an answer, the candidate runs in this process.
A process with other threads running (a fit inside a thread pool, Optuna's
``n_jobs``) is not forked either: a lock another thread holds at the fork
stays held in the child.  tqdm's monitor thread is the one exception
allowed; children get a fresh tqdm lock.  Children use one torch thread;
the warnings they raise are raised again here, when their result is read.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import warnings
from collections.abc import Callable

import torch
from tqdm import tqdm

__all__ = ["first_accepted", "effective_jobs"]


def effective_jobs(n_jobs: int | None, n_candidates: int) -> int:
    """How many candidates run at once: ``n_jobs`` (``-1``: every core), at most the cores and the candidates.

    1 where the ``fork`` start method is missing (not Linux), and off the
    main thread or beside other running threads (the module docstring says why).
    """
    if not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods():
        return 1
    others = [t for t in threading.enumerate()
              if t is not threading.current_thread() and type(t).__name__ != "TMonitor"]
    if threading.current_thread() is not threading.main_thread() or others:
        return 1
    cores = len(os.sched_getaffinity(0))
    wanted = cores if n_jobs is None or int(n_jobs) == -1 else int(n_jobs)
    return max(1, min(wanted, cores, int(n_candidates)))


def _child(make: Callable, k: int, conn) -> None:
    torch.set_num_threads(1)
    tqdm.set_lock(threading.RLock())  # the parent's may have been held by its monitor thread at the fork
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = make(k)
        conn.send(("ok", out, [(w.message, w.category) for w in caught]))
    except BaseException as exc:  # noqa: BLE001  (handed to the parent, which raises it)
        conn.send(("error", exc, []))
    finally:
        conn.close()


class _Running:
    """A candidate computing in a forked child."""

    def __init__(self, ctx, make: Callable, k: int):
        self.k, self.make = k, make
        self.recv, send = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_child, args=(make, k, send), daemon=True)
        self.process.start()
        send.close()

    def result(self):
        try:
            status, payload, caught = self.recv.recv()
        except (EOFError, OSError):  # the child died without an answer: compute it here
            status, payload, caught = "ok", self.make(self.k), []
        finally:
            self.recv.close()
            self.process.join()
        if status == "error":
            raise payload
        for message, category in caught:
            warnings.warn(message, category, stacklevel=3)
        return payload

    def stop(self) -> None:
        self.process.terminate()
        self.process.join()
        self.recv.close()


def first_accepted(make: Callable[[int], object], n: int, n_jobs: int, accept: Callable[[object], bool]) -> list:
    """``[make(0), make(1), …]`` up to and including the first result ``accept`` takes (all ``n`` if none).

    Parameters
    ----------
    make : callable ``k -> result``
        One candidate; deterministic given ``k`` (its seed drawn beforehand).
    n : int
        Number of candidates.
    n_jobs : int
        Candidates computed at once (see :func:`effective_jobs`); 1 is the
        plain sequential loop.
    accept : callable ``result -> bool``

    Returns
    -------
    list
        The results in candidate order.
    """
    if n_jobs <= 1:
        out = []
        for k in range(n):
            out.append(make(k))
            if accept(out[-1]):
                break
        return out
    ctx = multiprocessing.get_context("fork")
    out, threads = [], torch.get_num_threads()
    torch.set_num_threads(1)  # one thread per candidate: the cores are shared out between them
    try:
        for start in range(0, n, n_jobs):
            batch = range(start, min(start + n_jobs, n))
            running = [_Running(ctx, make, k) for k in batch[1:]]
            try:
                out.append(make(batch[0]))
                if accept(out[-1]):
                    return out
                for job in list(running):
                    running.remove(job)
                    out.append(job.result())
                    if accept(out[-1]):
                        return out
            finally:
                for job in running:
                    job.stop()
        return out
    finally:
        torch.set_num_threads(threads)

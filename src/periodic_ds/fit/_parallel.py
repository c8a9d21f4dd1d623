"""The fit's restarts on several cores: candidates in order, ``n_jobs`` at a time, until one is accepted.

:func:`first_accepted` runs ``make(k)`` for ``k = 0, 1, …`` in forked child
processes, ``n_jobs`` at a time: the next candidate starts as soon as a
child finishes, whichever it was, and the results are read in candidate
order.  The first result that ``accept`` takes ends the search, and the
children still running are stopped.  Each candidate draws its own seed beforehand, so the results, and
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

What a child writes to ``sys.stderr`` (its progress bars, its messages) is
relayed over its pipe and shown here: each running child's latest bar on a
line of its own, whole lines (a message) above them, so that two children's
output never interleaves on one line.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import pickle
import re
import sys
import threading
import time
import warnings
from collections.abc import Callable

import torch
from tqdm import tqdm
from tqdm.auto import tqdm as tqdm_auto

__all__ = ["first_accepted", "effective_jobs"]


def effective_jobs(n_jobs: int, n_candidates: int) -> int:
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
    wanted = cores if int(n_jobs) == -1 else int(n_jobs)
    return max(1, min(wanted, cores, int(n_candidates)))


def _outcome(make: Callable, k: int) -> tuple:
    """``("ok", make(k), warnings)`` or ``("error", exception, warnings)``: what a candidate hands back."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = ("ok", make(k))
        except Exception as exc:  # noqa: BLE001  (raised again by the caller, in candidate order)
            out = ("error", exc)
    return (*out, [(w.message, w.category) for w in caught])


_ESCAPES = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # a terminal's cursor moves (tqdm's nested bars)
_PROGRESS = "progress"


class _Relay:
    """A child's ``sys.stderr``: whole lines and the latest unfinished line (a bar) go to the parent.

    A progress bar redraws its line after a carriage return; the text after
    the last one is the bar as it stands, sent at most every
    ``min_interval`` seconds (and at once when it is cleared).  A line that
    ends in a newline is a message, sent as it is.
    """

    def __init__(self, conn, min_interval: float = 0.2):
        self._conn, self._min_interval, self._parent = conn, min_interval, os.getppid()
        self._partial, self._sent, self._last = "", "", 0.0

    def _send(self, kind: str, text: str) -> None:
        if os.getppid() != self._parent:  # the parent died: nobody reads this pipe, nobody wants the result
            os._exit(1)
        try:
            self._conn.send_bytes(pickle.dumps((_PROGRESS, kind, text)))
        except (OSError, ValueError):  # the parent closed the pipe: it has stopped this candidate
            os._exit(1)

    def write(self, text) -> int:
        self._partial += _ESCAPES.sub("", str(text))
        *lines, self._partial = self._partial.split("\n")
        for line in lines:
            shown = line.rsplit("\r", 1)[-1].rstrip()
            if shown.strip():
                self._send("line", shown)
        bar = self._partial.rsplit("\r", 1)[-1].rstrip()
        now = time.monotonic()
        if bar != self._sent and (not bar.strip() or now - self._last >= self._min_interval):
            self._send("status", bar)
            self._sent, self._last = bar, now
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def _child(make: Callable, k: int, conn, others=()) -> None:
    for other in others:  # the parent's ends of the other children's pipes: only the parent may hold them, so
        other.close()  # that a child whose parent died gets an error on its pipe instead of blocking on it
    torch.set_num_threads(1)
    for cls in {tqdm, tqdm_auto}:  # tqdm.auto's class keeps a lock of its own once it has drawn a bar
        cls.set_lock(threading.RLock())  # the parent's may have been held by its monitor thread at the fork
        if "_instances" in vars(cls):
            cls._instances.clear()  # the parent's bars (its status lines): this child must not redraw them
    sys.stderr = _Relay(conn)
    try:  # plain pickle, by value: the pipe's default pickler would hand torch tensors over as file
        conn.send_bytes(pickle.dumps(_outcome(make, k)))  # descriptors that die with this child
    finally:
        conn.close()


class _Display:
    """The children's relayed output, here: one status line per running child, their messages above."""

    def __init__(self):
        self._bars = {}

    def show(self, k: int, kind: str, text: str) -> None:
        if kind == "line":
            tqdm_auto.write(text, file=sys.stderr)
        elif not text.strip():
            self.clear(k)
        else:
            if k not in self._bars:
                self._bars[k] = tqdm_auto(total=None, bar_format="{desc}", leave=False, file=sys.stderr)
            self._bars[k].set_description_str(text)

    def clear(self, k: int) -> None:
        bar = self._bars.pop(k, None)
        if bar is not None:
            bar.close()

    def close(self) -> None:
        for k in list(self._bars):
            self.clear(k)


class _Running:
    """A candidate computing in a forked child."""

    def __init__(self, ctx, make: Callable, k: int, others=()):
        self.k, self.make = k, make
        self.recv, send = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_child, args=(make, k, send, [self.recv, *others]), daemon=True)
        self.process.start()
        send.close()

    def collect(self, display: _Display) -> tuple | None:
        """The child's next message: None for its progress (shown on ``display``), else its outcome.

        A child that died without an outcome has its candidate computed here.
        """
        try:
            message = pickle.loads(self.recv.recv_bytes())  # our own forked child's bytes, over a private pipe
        except Exception:  # noqa: BLE001  (no answer, or one that does not unpickle: computed here instead)
            message = None
        if message is not None and message[0] == _PROGRESS:
            display.show(self.k, message[1], message[2])
            return None
        display.clear(self.k)
        self.recv.close()
        self.process.join()
        return _outcome(self.make, self.k) if message is None else message

    def stop(self) -> None:
        self.process.terminate()
        self.process.join()
        self.recv.close()


def _deliver(outcome: tuple):
    status, payload, caught = outcome
    for message, category in caught:
        warnings.warn(message, category, stacklevel=4)
    if status == "error":
        raise payload
    return payload


def first_accepted(make: Callable[[int], object], n: int, n_jobs: int, accept: Callable[[object], bool],
                   on_result: Callable[[int, object], None] | None = None) -> list:
    """``[make(0), make(1), …]`` up to and including the first result ``accept`` takes (all ``n`` if none).

    With ``n_jobs > 1`` the candidates run in forked children, ``n_jobs`` at
    a time: a new one starts, in order, as soon as one finishes, and the
    results are read in candidate order (warnings and exceptions too), so
    that the outcome is the sequential loop's.

    Parameters
    ----------
    make : callable ``k -> result``
        One candidate; deterministic given ``k`` (its seed drawn beforehand).
    n : int
        Number of candidates.
    n_jobs : int
        Candidates computed at once (see :func:`effective_jobs`); 1 is the
        plain sequential loop in this process.
    accept : callable ``result -> bool``
    on_result : callable ``(k, result) -> None``, optional
        Called in this process as each result is read, in order (progress).

    Returns
    -------
    list
        The results in candidate order.
    """
    out = []
    if n_jobs <= 1:
        for k in range(n):
            out.append(make(k))
            if on_result is not None:
                on_result(k, out[-1])
            if accept(out[-1]):
                break
        return out
    ctx = multiprocessing.get_context("fork")
    running, finished, started, display = {}, {}, 0, _Display()
    try:
        while len(out) < n:
            while len(running) < n_jobs and started < n:
                running[started] = _Running(ctx, make, started, [job.recv for job in running.values()])
                started += 1
            if len(out) not in finished:  # wait for any child, keep its outcome until its turn
                ready = multiprocessing.connection.wait([job.recv for job in running.values()])
                for job in [job for job in running.values() if job.recv in ready]:
                    outcome = job.collect(display)
                    if outcome is not None:
                        finished[job.k] = outcome
                        del running[job.k]
                continue
            out.append(_deliver(finished.pop(len(out))))
            if on_result is not None:
                on_result(len(out) - 1, out[-1])
            if accept(out[-1]):
                break
        return out
    finally:
        for job in running.values():
            job.stop()
        display.close()

"""The loop of a worker process that runs requests sent over a pipe (the drawing page's fitting process).

It imports nothing from the package and nothing heavy itself, so a worker
costs only the imports of the tasks it is told to preload.  The protocol, on
a duplex :func:`multiprocessing.Pipe`: the worker sends ``("ready", pid)``;
each request is ``(function, args)``, acknowledged with ``("started", None)``
and answered with ``("done", result)``; ``None`` (or the pipe's end) stops it.
A task's exception is answered as ``{"error": message}``.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading

__all__ = ["worker_main"]


def worker_main(conn, preload=()) -> None:
    """The worker process: import ``preload``, then run ``(function, args)`` requests from ``conn`` until told to stop.

    It leads its own process group (a terminal's Ctrl-C goes to the server,
    which stops it), turns SIGTERM into ``SystemExit`` so that a fit's
    ``finally`` blocks stop the children it forked, and on Linux asks for
    SIGTERM when the server dies.  tqdm gets a thread lock instead of its
    default ``multiprocessing`` lock: the worker holds no named semaphore.
    """
    os.setpgrp()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    for name in preload:  # the task's module (for the page, the fit's: torch, numba kernels) before "ready"
        importlib.import_module(name)
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    conn.send(("ready", os.getpid()))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        function, args = request
        try:
            conn.send(("started", None))
            out = function(*args)
        except Exception as exc:  # noqa: BLE001 - reported on the page, in words
            out = {"error": f"the fit failed ({type(exc).__name__}: {exc})"}
        try:
            conn.send(("done", out))
        except (OSError, ValueError):
            return

"""Fitting in a worker process, so that the page never waits on the server.

:class:`JobManager` keeps a bounded queue of fits and runs them one at a time
in a ``spawn``-ed worker process, driven by one dispatcher thread over a
private pipe (no ``multiprocessing`` queue, so no named semaphore is ever
created: nothing can leak when a worker is stopped).  The worker writes its
stage to ``status.json`` in the job's folder (atomically, read on every
poll), fits, runs :func:`periodic_ds.verify.verify`, and saves the model
there as ``model.safetensors``; the server then reads the model from that
file (safetensors: no pickled model crosses the process boundary).

Limits (docs/design.md, section 2.21): at most ``max_waiting`` fits wait
behind the running one (:class:`QueueFull` beyond, a 429 on the page); a fit
that runs longer than ``max_seconds`` is stopped with a message; a worker
that dies (killed, out of memory) fails its job with a message and a fresh
worker takes the next one.  The worker runs in its own process group, so
that a stop reaches the processes a fit forks (``n_jobs``) and a Ctrl-C in
the terminal reaches only the server, which then stops the worker itself.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import queue
import re
import signal
import sys
import threading
import time
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .._worker import worker_main
from ..datasets import Demonstration
from ..errors import DemonstrationError
from ..fit import PeriodicDS
from ..io import write_json
from ..verify import verify

__all__ = ["FIT_PRESETS", "VERIFY_SETTINGS", "MAX_WAITING", "MAX_FIT_SECONDS", "Job", "JobManager", "QueueFull",
           "run_fit"]

#: Estimator settings of the page's two choices: "quick" (fewer epochs and restarts) and "full" (the defaults).
FIT_PRESETS = {"quick": {"epochs": 300, "n_init": 2, "gp_max_points": 200, "random_state": 0},
               "full": {"random_state": 0}}
#: The verify run after each fit (a few seconds): grid points per axis and basin starts per axis.
VERIFY_SETTINGS = {"grid": 80, "basin": 4}
#: Fits that may wait behind the running one before the page answers 429 (a fit takes a few seconds).
MAX_WAITING = 3
#: Wall-time limit of one fit (s): the full preset's slowest fit here is about 10 s (five trainings of a shape
#: the flow does not fit first), so 10 minutes leaves room for a machine many times slower and still ends a fit
#: that runs away.
MAX_FIT_SECONDS = 600.0
#: After a stop request (SIGTERM), how long the worker has to end its fit cleanly before it is killed (s).
STOP_GRACE = 5.0
MODEL_FILE = "model.safetensors"
STATUS_FILE = "status.json"
_BAR = re.compile(r"learning V \((\d+)/(\d+)[^)]*\):\s*(\d+)%")


class _Progress:
    """A stand-in for ``sys.stderr`` in the worker: turns the training's tqdm bar into ``status.json`` stages."""

    def __init__(self, status):
        self._status, self._last = status, 0.0

    def write(self, text):
        found = _BAR.findall(text)
        now = time.monotonic()
        if found and now - self._last > 0.3:
            k, n, pct = found[-1]
            self._status(f"learning the energy V (training {k} of at most {n}): {pct}%")
            self._last = now
        return len(text)

    def flush(self):
        pass


def _status_writer(job_dir: Path):
    def status(stage: str):
        write_json(job_dir / STATUS_FILE, {"stage": stage, "time": time.time()})
    return status


def run_fit(job_dir: str, positions, dt: float, params: dict) -> dict:
    """Fit, verify and save one model (runs in the worker process).

    Parameters
    ----------
    job_dir : str
        The job's folder: ``status.json`` and ``model.safetensors`` are written there.
    positions : ndarray of shape (n, 2)
        The prepared demonstration, sampled every ``dt`` seconds.
    dt : float
    params : dict
        ``PeriodicDS`` keyword arguments.

    Returns
    -------
    dict
        ``verify`` (:meth:`VerifyReport.to_dict`), ``warnings`` (list of str),
        ``fit_seconds``, ``verify_seconds``, ``energy``, ``period``; or
        ``{"error": message}`` when the fit refused the data or failed.
    """
    torch.set_num_threads(1)
    folder = Path(job_dir)
    status = _status_writer(folder)
    status("fitting the GP of the demonstrated velocities")
    t0 = time.perf_counter()
    stderr = sys.stderr
    try:
        demo = Demonstration(positions, dt=dt, name="drawn loop")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sys.stderr = _Progress(status)
            try:
                model = PeriodicDS(verbose=True, **params).fit(demo)
            finally:
                sys.stderr = stderr
        fit_s = time.perf_counter() - t0
        status("verifying the model")
        t0 = time.perf_counter()
        report = verify(model, **VERIFY_SETTINGS)
        verify_s = time.perf_counter() - t0
        status("saving the model")
        model.save(folder / MODEL_FILE)
    except (DemonstrationError, ValueError) as exc:
        return {"error": str(exc)}
    except Exception as exc:  # the page shows whatever went wrong, in words
        return {"error": f"the fit failed ({type(exc).__name__}: {exc})"}
    return {"verify": report.to_dict(), "warnings": sorted({str(w.message) for w in caught}),
            "fit_seconds": fit_s, "verify_seconds": verify_s, "energy": model.training_.get("energy"),
            "period": float(model.period_)}


class QueueFull(RuntimeError):
    """The queue holds :data:`MAX_WAITING` fits already; ``retry_after`` (s) is when one more may fit in."""

    def __init__(self, message: str, retry_after: int):
        super().__init__(message)
        self.retry_after = retry_after


@dataclass
class Job:
    """One fit: its folder, state and, once done, the fitted model read back from its file.

    ``state`` is ``"queued"``, ``"fitting"``, ``"done"`` or ``"error"``.
    """

    id: str
    folder: Path
    preset: str
    view: list
    notes: list
    stroke: list
    task: tuple = ()
    state: str = "queued"
    error: str | None = None
    result: dict | None = None
    model: PeriodicDS | None = None
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    done: threading.Event = field(default_factory=threading.Event)

    def status(self) -> dict:
        """JSON-ready state for the page's poll (``stage`` from the worker's ``status.json``)."""
        stage = None
        path = self.folder / STATUS_FILE
        if self.state == "fitting" and path.exists():
            try:
                stage = json.loads(path.read_text())["stage"]
            except (OSError, ValueError, KeyError):
                stage = None
        end = self.finished if self.finished is not None else time.time()
        out = {"id": self.id, "state": self.state, "stage": stage, "elapsed": round(end - self.created, 1),
               "preset": self.preset, "notes": self.notes}
        if self.state == "error":
            out["error"] = self.error
        if self.state == "done":
            out["result"] = dict(self.result, model=self.id, view=self.view, stroke=self.stroke)
        return out


class _NotStarted(Exception):
    """The worker died before it took the request (it was dying already): the request may go to a new one."""


class _Worker:
    """One spawned worker process and the server's end of its pipe."""

    def __init__(self, preload: tuple = ()):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=worker_main, args=(child, preload), name="periodic-ds fit worker")
        self.process.start()
        child.close()
        self.pid = self.process.pid
        self.ready = self.stopped = False

    def run(self, function: Callable, args: tuple, limit: float, stopping: threading.Event) -> dict:
        """``function(*args)`` in the worker: its dict, or ``{"error": ...}`` if it died, ran over or was stopped."""
        t0, started = time.monotonic(), False
        try:
            if not self.ready:
                self._wait_ready(t0, limit, stopping)
            self.conn.send((function, args))
            while True:
                if stopping.is_set():
                    return {"error": "the server is stopping: the fit was cancelled"}
                if self.conn.poll(0.2):
                    kind, out = self.conn.recv()
                    if kind == "done":
                        return out
                    started = True
                    continue
                if not self.process.is_alive():
                    raise EOFError
                if time.monotonic() - t0 > limit:
                    self.stop()
                    return {"error": f"the fit ran for more than {limit:g} s, the page's limit per fit, and was "
                                     "stopped; draw a simpler loop or use the quick fit"}
        except (EOFError, OSError, BrokenPipeError):
            if stopping.is_set():
                return {"error": "the server is stopping: the fit was cancelled"}
            if not started:
                raise _NotStarted from None
            self.process.join(1.0)
            code = self.process.exitcode
            how = (f"killed by signal {-code}" if code is not None and code < 0 else
                   f"exit code {code}" if code is not None else "no exit code")
            return {"error": f"the fitting process stopped unexpectedly ({how}; out of memory?); the server "
                             "started a new one: press Fit to try again"}

    def _wait_ready(self, t0: float, limit: float, stopping: threading.Event) -> None:
        while not self.conn.poll(0.2):
            if not self.process.is_alive() or stopping.is_set() or time.monotonic() - t0 > limit:
                raise EOFError
        self.conn.recv()
        self.ready = True

    def alive(self) -> bool:
        return not self.stopped and self.process.is_alive()

    def stop(self, grace: float = STOP_GRACE) -> None:
        """End the worker: ask it to, then SIGTERM (its fit's ``finally`` blocks run), then kill its process group."""
        if self.stopped:
            return
        self.stopped = True
        if self.process.is_alive():
            try:
                self.conn.send(None)  # an idle worker ends on its own
            except (OSError, ValueError):
                pass
            self.process.join(0.5)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(grace)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(grace)
        try:  # whatever the fit forked and SIGTERM did not end shares the worker's process group
            os.killpg(self.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError, TypeError):
            pass
        self.conn.close()
        if self.process.exitcode is not None:
            self.process.close()


class JobManager:
    """A bounded queue of fits, run one at a time in a ``spawn``-ed worker process; each job's files in ``root``.

    Parameters
    ----------
    root : path
        Folder for the jobs' folders (one per job: status, model, downloads).
    max_waiting : int, default :data:`MAX_WAITING`
        Fits that may wait behind the running one; :meth:`submit` raises
        :class:`QueueFull` beyond.
    max_seconds : float, default :data:`MAX_FIT_SECONDS`
        Wall-time limit of one fit (the worker's start-up included); the fit
        is then stopped and its job fails with a message.
    task : callable, default :func:`run_fit`
        What the worker runs for a job, ``task(job_dir, positions, dt, params) -> dict``
        (a module-level function: it is sent to the worker by reference).
    """

    def __init__(self, root, *, max_waiting: int = MAX_WAITING, max_seconds: float = MAX_FIT_SECONDS,
                 task: Callable = None):
        if int(max_waiting) < 0 or not (float(max_seconds) > 0):
            raise ValueError(f"max_waiting must be >= 0 and max_seconds > 0, got {max_waiting}, {max_seconds}")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.max_waiting, self.max_seconds = int(max_waiting), float(max_seconds)
        self._task = run_fit if task is None else task
        self._preload = (self._task.__module__,)  # what the worker imports before it says it is ready
        self._jobs: dict = {}
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue()
        self._pending = 0  # accepted and not finished (running or waiting)
        self._durations: list = []
        self._stopping = threading.Event()
        self._worker: _Worker | None = None
        self._warm = threading.Event()
        self._thread = threading.Thread(target=self._dispatch, name="periodic-ds fit dispatcher", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the queue
    def warm_up(self) -> None:
        """Start the worker now (its imports take seconds), instead of at the first fit."""
        self._warm.set()
        self._queue.put(("warm", None))

    def submit(self, demonstration: Demonstration, preset: str, *, view, notes=(), stroke=()) -> Job:
        """Queue the fit of ``demonstration`` with :data:`FIT_PRESETS` ``[preset]``; returns the job at once.

        Raises
        ------
        QueueFull
            ``max_waiting`` fits wait already.
        RuntimeError
            The manager is shutting down.
        """
        if preset not in FIT_PRESETS:
            raise ValueError(f"unknown fit preset {preset!r}: use one of {sorted(FIT_PRESETS)}")
        with self._lock:
            if self._stopping.is_set():
                raise RuntimeError("the server is stopping")
            if self._pending >= 1 + self.max_waiting:
                waiting = self._pending - 1
                raise QueueFull(f"one fit is running and {waiting} fit(s) are already waiting for the fitting "
                                f"process (at most {self.max_waiting}): try again in {self.retry_after()} s",
                                self.retry_after())
            job_id = uuid.uuid4().hex[:12]
            folder = self.root / job_id
            folder.mkdir()
            job = Job(id=job_id, folder=folder, preset=preset, view=list(view), notes=list(notes),
                      stroke=list(stroke), task=(str(folder), demonstration.positions, demonstration.dt,
                                                 FIT_PRESETS[preset]))
            self._jobs[job_id] = job
            self._pending += 1
        self._queue.put(("job", job))
        return job

    def retry_after(self) -> int:
        """Seconds until the queue has room, about: the running fit and those waiting, at the mean fit time."""
        mean = sum(self._durations[-10:]) / len(self._durations[-10:]) if self._durations else 30.0
        return max(1, math.ceil(mean * self._pending / (1 + self.max_waiting)))

    @property
    def pending(self) -> int:
        """Fits accepted and not finished: the running one and those waiting behind it."""
        return self._pending

    @property
    def worker_pid(self) -> int | None:
        """The worker process's id (None before it starts)."""
        worker = self._worker
        return worker.pid if worker is not None else None

    def get(self, job_id: str) -> Job | None:
        """The job of that id, or None."""
        with self._lock:
            return self._jobs.get(job_id)

    # ------------------------------------------------------------------ the dispatcher thread
    def _ensure_worker(self) -> _Worker:
        if self._worker is None or not self._worker.alive():
            if self._worker is not None:
                self._worker.stop()
            self._worker = _Worker(self._preload)
        return self._worker

    def _dispatch(self) -> None:
        while True:
            kind, job = self._queue.get()
            if kind == "stop":
                return
            if self._stopping.is_set():
                if job is not None:
                    self._fail(job, "the server stopped before this fit ran")
                continue
            if kind == "warm":
                self._ensure_worker()
                continue
            with self._lock:
                job.state, job.started = "fitting", time.time()
            try:
                out = self._ensure_worker().run(self._task, job.task, self.max_seconds, self._stopping)
            except _NotStarted:  # a worker that had died while idle: the job goes to a fresh one, once
                self._worker.stop()
                self._worker = None
                try:
                    out = self._ensure_worker().run(self._task, job.task, self.max_seconds, self._stopping)
                except _NotStarted:
                    out = {"error": "the fitting process could not be started; restart periodic-ds app"}
            if "error" not in out:
                self._durations.append(time.time() - job.started)
                try:
                    job.model = PeriodicDS.load(job.folder / MODEL_FILE)
                except (OSError, ValueError) as exc:
                    out = {"error": f"the fitted model could not be read back: {exc}"}
            if "error" in out:
                self._fail(job, out["error"])
            else:
                job.result, job.finished, job.state = out, time.time(), "done"
                self._finished(job)
            if self._worker is not None and not self._worker.alive() and not self._stopping.is_set():
                self._worker.stop()
                self._worker = _Worker(self._preload) if self._warm.is_set() else None  # fresh, warm for the next

    def _fail(self, job: Job, message: str) -> None:
        job.error, job.finished, job.state = message, time.time(), "error"
        self._finished(job)

    def _finished(self, job: Job) -> None:
        with self._lock:
            self._pending -= 1
        job.done.set()

    def shutdown(self) -> None:
        """Cancel queued fits and stop the worker, also in the middle of a fit (so that Ctrl-C does not wait).

        Returns when the worker (and any process its fit forked) is gone.
        """
        with self._lock:
            self._stopping.set()
        self._queue.put(("stop", None))
        self._thread.join(STOP_GRACE + 2.0)  # the running fit's wait loop sees the flag within 0.2 s
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.stop()
        while True:
            try:
                kind, job = self._queue.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                self._fail(job, "the server stopped before this fit ran")

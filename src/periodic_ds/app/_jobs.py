"""Fitting in a worker process, so that the page never waits on the server.

:class:`JobManager` runs each fit in a ``spawn``-ed worker process of a
:class:`concurrent.futures.ProcessPoolExecutor` (one worker: fits queue up).
The worker writes its stage to ``status.json`` in the job's folder (atomically,
read on every poll), fits, runs :func:`periodic_ds.verify.verify`, and saves the
model there as ``model.safetensors``; the server then reads the model from that
file (safetensors: no pickled model crosses the process boundary).
"""

from __future__ import annotations

import json
import multiprocessing
import re
import sys
import threading
import time
import uuid
import warnings
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..datasets import Demonstration
from ..errors import DemonstrationError
from ..fit import PeriodicDS
from ..io import write_json
from ..verify import verify

__all__ = ["FIT_PRESETS", "VERIFY_SETTINGS", "Job", "JobManager", "run_fit"]

#: Estimator settings of the page's two choices: "quick" (fewer epochs and restarts) and "full" (the defaults).
FIT_PRESETS = {"quick": {"epochs": 300, "n_init": 2, "gp_max_points": 200, "random_state": 0},
               "full": {"random_state": 0}}
#: The verify run after each fit (a few seconds): grid points per axis and basin starts per axis.
VERIFY_SETTINGS = {"grid": 80, "basin": 4}
MODEL_FILE = "model.safetensors"
STATUS_FILE = "status.json"
_BAR = re.compile(r"learning V \((\d+)/(\d+)[^)]*\):\s*(\d+)%")
_CHECKS = re.compile(r"checking V \((\d+)/(\d+)\): (\d+)/(\d+) stages[^\r\n]*?, ([a-z ]+?)\s*(?:\r|\n|\x1b|$)")
_COMPILE = "compiling the run-time kernels"


class _Progress:
    """A stand-in for ``sys.stderr`` in the worker: turns the fit's progress into ``status.json`` stages.

    The training's bar (``learning V (k/n …): p%``), the checks of each
    candidate (``checking V (k/n): i/j stages …, name``) and the first run's
    compile message.
    """

    def __init__(self, status):
        self._status, self._last = status, 0.0

    def write(self, text):
        now = time.monotonic()
        if _COMPILE in text:
            self._status("compiling the run-time kernels (first run only: up to 2 minutes)")
            self._last = now
            return len(text)
        bars, checks = _BAR.findall(text), _CHECKS.findall(text)
        if (bars or checks) and now - self._last > 0.3:
            if bars:
                k, n, pct = bars[-1]
                self._status(f"learning the energy V (training {k} of at most {n}): {pct}%")
            else:
                k, n, done, total, stage = checks[-1]
                self._status(f"checking training {k} of at most {n}: {stage} (step {int(done) + 1} of {total})")
            self._last = now
        return len(text)

    def flush(self):
        pass


def _status_writer(job_dir: Path):
    def status(stage: str):
        write_json(job_dir / STATUS_FILE, {"stage": stage, "time": time.time()})
    return status


def _warm_up() -> bool:
    """Run in the worker once at start: its imports (torch, numba kernels) are then paid before the first fit."""
    return True


def run_fit(job_dir: str, positions, dt: float, params: dict, name: str = "drawn loop") -> dict:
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
    name : str
        The demonstration's name (an uploaded file's stem).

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
        demo = Demonstration(positions, dt=dt, name=name)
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


@dataclass
class Job:
    """One fit: its folder, state and, once done, the fitted model read back from its file.

    ``state`` is ``"queued"``, ``"fitting"``, ``"done"`` or ``"error"``; ``name`` is what the page calls the
    demonstration ("your stroke", or an uploaded file's name).
    """

    id: str
    folder: Path
    preset: str
    view: list
    notes: list
    stroke: list
    name: str = "your stroke"
    state: str = "queued"
    error: str | None = None
    result: dict | None = None
    model: PeriodicDS | None = None
    created: float = field(default_factory=time.time)
    finished: float | None = None
    future: Future | None = None

    def status(self) -> dict:
        """JSON-ready state for the page's poll (``stage`` from the worker's ``status.json``)."""
        stage = None
        path = self.folder / STATUS_FILE
        if self.state in ("queued", "fitting") and path.exists():
            try:
                stage = json.loads(path.read_text())["stage"]
                self.state = "fitting"
            except (OSError, ValueError, KeyError):
                stage = None
        end = self.finished if self.finished is not None else time.time()
        out = {"id": self.id, "state": self.state, "stage": stage, "elapsed": round(end - self.created, 1),
               "preset": self.preset, "notes": self.notes, "name": self.name}
        if self.state == "error":
            out["error"] = self.error
        if self.state == "done":
            out["result"] = dict(self.result, model=self.id, view=self.view, stroke=self.stroke)
        return out


class JobManager:
    """Queue fits on one ``spawn``-ed worker process; keep each job's files in ``root``.

    Parameters
    ----------
    root : path
        Folder for the jobs' folders (one per job: status, model, downloads).
    """

    def __init__(self, root):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._jobs: dict = {}
        self._lock = threading.Lock()
        self._pool = self._new_pool()

    @staticmethod
    def _new_pool() -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))

    def warm_up(self) -> Future:
        """Start the worker now (its imports take seconds), instead of at the first fit."""
        return self._pool.submit(_warm_up)

    def submit(self, demonstration: Demonstration, preset: str, *, view, notes=(), stroke=(),
               name: str = "your stroke") -> Job:
        """Queue the fit of ``demonstration`` with :data:`FIT_PRESETS` ``[preset]``; returns the job at once.

        ``name`` is what the page calls it ("your stroke", or the uploaded file's name).
        """
        if preset not in FIT_PRESETS:
            raise ValueError(f"unknown fit preset {preset!r}: use one of {sorted(FIT_PRESETS)}")
        job_id = uuid.uuid4().hex[:12]
        folder = self.root / job_id
        folder.mkdir()
        job = Job(id=job_id, folder=folder, preset=preset, view=list(view), notes=list(notes), stroke=list(stroke),
                  name=str(name))
        args = (run_fit, str(folder), demonstration.positions, demonstration.dt, FIT_PRESETS[preset],
                demonstration.name or "drawn loop")
        with self._lock:
            self._jobs[job_id] = job
            try:
                job.future = self._pool.submit(*args)
            except BrokenProcessPool:  # the worker died (killed, out of memory): start a new one
                self._pool = self._new_pool()
                job.future = self._pool.submit(*args)
        job.future.add_done_callback(lambda f: self._finish(job, f))
        return job

    def _finish(self, job: Job, future: Future) -> None:
        try:
            out = future.result()
        except BrokenProcessPool:
            out = {"error": "the fitting process stopped unexpectedly (out of memory?); press Fit to try again"}
        except Exception as exc:  # reported on the page
            out = {"error": f"the fit failed ({type(exc).__name__}: {exc})"}
        if "error" not in out:
            try:
                job.model = PeriodicDS.load(job.folder / MODEL_FILE)
            except (OSError, ValueError) as exc:
                out = {"error": f"the fitted model could not be read back: {exc}"}
        job.finished = time.time()
        if "error" in out:
            job.error, job.state = out["error"], "error"
        else:
            job.result, job.state = out, "done"

    def get(self, job_id: str) -> Job | None:
        """The job of that id, or None."""
        with self._lock:
            return self._jobs.get(job_id)

    def shutdown(self) -> None:
        """Cancel queued fits and stop the worker, also in the middle of a fit (so that Ctrl-C does not wait)."""
        terminate = getattr(self._pool, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
            return
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if process.is_alive():
                process.terminate()

"""Automatic hyperparameters for :class:`~periodic_ds.PeriodicDS` with Optuna.

:func:`tune` searches

==================  ==========================================  ============
parameter           meaning                                     range
==================  ==========================================  ============
``gamma``           ``γ`` of eq. 5                              0.3 – 5, log
``mu1``             weight of ``J_c + J_t``                     0.03 – 3, log
``convergence``     the convergence rate of ``V`` per radian    3 – 40, log
                    of the loop's phase (``d/c = convergence
                    × 2π / T``, eq. 11)
``width``           hidden width of the four networks           6 … 20
``center_init``     "auto", "centroid" or "mean"
==================  ==========================================  ============

and scores each trial on a *held-out* part of the demonstration
(:func:`split_holdout`: a demonstration is several loops of one shape, so
the model is fitted on all but its last loop and must reproduce that loop):

``score = mean_rel + ¼ hausdorff_rel + penalty × (number of failed verify checks)``

with ``mean_rel`` and ``hausdorff_rel`` the phase-free distances (mean
curve distance and Hausdorff, see :func:`holdout_score`) between the
settled rollout from the held-out loop's first point and that loop, over
the bounding-box diagonal,
and the checks those of a small :func:`~periodic_ds.verify.verify` run
(``penalty = 0.05``: a failed check costs as much as 5 % of the diagonal of
mean error).  Each trial reports intermediate values to Optuna's
:class:`~optuna.pruners.MedianPruner`, which stops a trial worse than the
median of earlier ones at the same step: step 0, the geometric validation
score of the trained energy (``training_["score"]``: level error, grid
points on the wrong side, inward gradients; free once trained); step 1,
the held-out accuracy (one rollout); step 2, the final score with the
verify penalties (grid and basin rollouts).  Pruning on a *short training*
would cost a second fit per trial, and a fit's time is dominated by its
fixed-cost rhythm calibration rollout, so the staged reports save more.

The study lives in an Optuna storage, by default a local SQLite file, so
several processes (or machines, with a server database URL) can work on one
study: run ``python -m periodic_ds.tuning --data NAME --storage URL --study
NAME`` (or ``periodic-ds tune``) in each.  Failed trials (bad data, a
diverging fit) are recorded with their error and do not stop the study.

A worker that dies mid-trial (killed, its machine lost) leaves its trial
RUNNING.  Database studies therefore keep a heartbeat: each running trial
records one every :data:`HEARTBEAT_INTERVAL` seconds, and a RUNNING trial
whose last heartbeat is older than :data:`STALE_AFTER` seconds is marked
FAIL by the next worker that starts :func:`tune` or a trial on the study,
which then queues the same parameters again (once), so the interrupted point
is not lost.  Resuming is running the same command again; ``until_complete``
(``--until-complete``) stops once the whole study holds that many complete
trials.
"""

from __future__ import annotations

import json
import os
import socket
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sklearn.base import clone

from . import datasets
from .datasets import MIN_POINTS, Demonstration, as_demonstrations, estimate_period, loop_problems
from .errors import DemonstrationError, TuningError
from .fit import PeriodicDS
from .geometry import point_to_curve_distance
from .io import write_json
from .metrics import bounding_box_diagonal, check_dt, rollout_horizon
from .system import as_system
from .verify import verify

__all__ = [
    "SEARCH_SPACE",
    "DEFAULT_BASE",
    "TuneResult",
    "TuningError",
    "fit_tuned",
    "tune",
    "split_holdout",
    "holdout_score",
    "suggest_params",
    "default_params",
    "resolve_storage",
    "fail_stale_trials",
    "HEARTBEAT_INTERVAL",
    "STALE_AFTER",
    "load_demonstrations",
    "main",
]

#: The searched hyperparameters: name -> (kind, choices or (low, high)).
SEARCH_SPACE = {
    "gamma": ("log", (0.3, 5.0)),
    "mu1": ("log", (0.03, 3.0)),
    "convergence": ("log", (3.0, 40.0)),
    "width": ("categorical", (6, 8, 10, 14, 20)),
    "center_init": ("categorical", ("auto", "centroid", "mean")),  # "auto": "inner" for the paper's energy
}
#: Fixed settings of every trial (overridden by ``base_params``): ``level`` is fixed at 1 (the rate is then
#: ``convergence × 2π / T``); one training per trial (``n_init=1``); the search
#: space (``width``) is the paper energy's, so the trials train it.
DEFAULT_BASE = {"level": 1.0, "n_init": 1, "gp_max_points": 200, "energy_type": "neum"}
#: Exceptions that mark a trial as failed (recorded) instead of stopping the study.
TRIAL_ERRORS = (DemonstrationError, ValueError, RuntimeError, ArithmeticError, np.linalg.LinAlgError)
DEFAULT_DB = "periodic_ds_tune.db"
#: Seconds between the heartbeats of a running trial in a database storage.
HEARTBEAT_INTERVAL = 60
#: Seconds without a heartbeat after which a RUNNING trial counts as its worker's death.  Generous:
#: a live worker that misses heartbeats this long (a long compiled call holding the interpreter)
#: would have its trial failed under it.
STALE_AFTER = 600


def _optuna():
    """Import Optuna, or explain how to install it."""
    try:
        import optuna
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("periodic_ds.tuning needs Optuna: pip install optuna (or the 'tune' extra)") from exc
    return optuna


@dataclass
class TuneResult:
    """Outcome of :func:`tune`: the best hyperparameters of the whole study.

    Attributes
    ----------
    best_params : dict
        Keyword arguments for :class:`~periodic_ds.PeriodicDS` (fixed and tuned).
    best_value : float
        Its held-out score (lower is better).
    best_trial : int
        Its trial number.
    best_metrics : dict
        ``mean_rel``, ``hausdorff_rel``, ``penalty``, ``failed`` of the best trial.
    study_name, storage : str
    n_complete, n_pruned, n_failed : int
        Trial counts of the whole study (all workers).
    trials : list of dict
        ``number``, ``state``, ``value``, ``params``, ``worker``, ``error`` of each trial.
    """

    best_params: dict
    best_value: float
    best_trial: int
    best_metrics: dict
    study_name: str
    storage: str
    n_complete: int
    n_pruned: int
    n_failed: int
    trials: list = field(default_factory=list)

    def model(self, **overrides):
        """A new (unfitted) :class:`~periodic_ds.PeriodicDS` with the best parameters."""
        return PeriodicDS(**{**self.best_params, **overrides})

    def to_dict(self) -> dict:
        """JSON-ready dict of every field."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def save(self, path) -> Path:
        """Write :meth:`to_dict` as JSON (atomically); returns the path."""
        return write_json(path, self.to_dict())


# --------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------


def split_holdout(demonstration, fraction: float | None = None):
    """Split a looping demonstration into a training part and a held-out tail.

    Parameters
    ----------
    demonstration : Demonstration or ndarray (n, d)
    fraction : float, optional
        Held-out share of the samples.  Default: the last period (from
        :func:`~periodic_ds.datasets.estimate_period`) when the rest still
        holds 1.25 periods (so its own period can be estimated), else the
        last 25 %, else the last 15 %: the first of these whose training part
        passes :func:`~periodic_ds.datasets.loop_problems` (``fit`` refuses
        the others).

    Returns
    -------
    train : Demonstration
        The first samples (positions, velocities and times kept).
    holdout : ndarray of shape (k, d)
        The remaining positions, starting at the last training sample.

    Raises
    ------
    DemonstrationError
        If either part would have fewer than ``MIN_POINTS`` samples.
    """
    demo = as_demonstrations(demonstration, "split_holdout")[0]
    n = demo.n_points
    if fraction is None:
        period = estimate_period(demo.positions)
        candidates = [round(0.75 * n), round(0.85 * n)]
        if period is not None and n - period >= max(MIN_POINTS, 1.25 * period):
            candidates.insert(0, n - period)
        # the training part must itself be a loop that fit accepts (a hand-drawn S may not
        # come back near its start within 1.4 loops): hold out less if it is not
        k = next((c for c in candidates if c >= MIN_POINTS and not loop_problems(demo.positions[:c, :2])),
                 candidates[0])
    else:
        if not 0 < float(fraction) < 1:
            raise DemonstrationError(f"fraction must be in (0, 1), got {fraction!r}")
        k = round((1 - float(fraction)) * n)
    k = int(k)
    if k < MIN_POINTS or n - k + 1 < MIN_POINTS:
        raise DemonstrationError(
            f"demonstration {demo.name!r} of {n} samples is too short to hold out a part: both parts "
            f"need {MIN_POINTS} samples (training {k}, held out {n - k + 1})")
    train = Demonstration(demo.positions[:k], demo.velocities[:k], dt=demo.dt, times=demo.times[:k],
                          name=f"{demo.name}[:{k}]", meta=dict(demo.meta, holdout_from=k))
    return train, np.array(demo.positions[k - 1:], float)


def load_demonstrations(spec: str, data_dir=None) -> list:
    """Demonstrations from a dataset name, a file, ``"synthetic"`` or ``"synthetic:KIND"``.

    Demonstrations with more than two coordinates keep x-y (tuning is planar).
    """
    return [d.select([0, 1]) if d.dim > 2 else d for d in datasets.load_spec(spec, data_dir=data_dir)]


# --------------------------------------------------------------------------
# scoring
# --------------------------------------------------------------------------


def holdout_score(model, holdouts, *, t_max: float | None = None, dt: float | None = None,
                  verify_grid: int = 60, verify_basin: int = 4, penalty: float = 0.05) -> dict:
    """Held-out accuracy of a fitted model, plus penalties from :func:`~periodic_ds.verify.verify`.

    Parameters
    ----------
    model : fitted PeriodicDS
    holdouts : list of ndarray (k_i, 2)
        Held-out loops (from :func:`split_holdout`).
    t_max, dt : float, optional
        Rollout from each held-out loop's first point; default ``max(10 s, 4
        periods)`` (at least 3 periods) and :func:`~periodic_ds.metrics.check_dt`.  Its
        last 1.5 periods are the settled loop.
    verify_grid, verify_basin : int
        Size of the verify run (grid points and basin starts per axis); a
        ``verify_grid`` of 0 skips it (no penalties).
    penalty : float, default 0.05
        Score added per failed check.

    Returns
    -------
    dict
        ``score``, ``mean_rel``, ``hausdorff_rel`` (worst over holdouts),
        ``penalty``, ``failed`` (names of failed checks).

    Notes
    -----
    The two directions of the phase-free distance: from the held-out samples
    to the settled loop (the loop reproduces the held-out path) and from the
    loop to the whole demonstration (training part and held-out part: the
    loop lies on the demonstrated shape, even where the held-out part is
    less than a loop).  ``mean_rel`` is the average of the two mean
    distances (:func:`~periodic_ds.metrics.mean_curve_distance` when the
    held-out part is the whole loop), ``hausdorff_rel`` the larger maximum
    (:func:`~periodic_ds.metrics.hausdorff`), both over the bounding-box
    diagonal.
    """
    system = as_system(model)
    holdouts = [np.asarray(h, float) for h in holdouts]
    diag = bounding_box_diagonal(np.concatenate(list(system.demonstrations) + holdouts))
    period = system.period
    t_max = rollout_horizon(period) if t_max is None else max(float(t_max), 3.0 * period)
    dt = check_dt(period) if dt is None else float(dt)
    starts = np.stack([h[0] for h in holdouts])
    paths = np.asarray(system.rollout(starts, t_max=t_max, dt=dt), float).reshape(len(starts), -1, 2)
    n_tail = max(2, int(round(min(0.5, 1.5 * period / t_max) * paths.shape[1])))
    refs = [np.asarray(d, float) for d in system.demonstrations] + holdouts
    mean_rel = haus_rel = 0.0
    for path, hold in zip(paths, holdouts):
        loop = path[-n_tail:]
        if not np.isfinite(loop).all():
            mean_rel = haus_rel = float("inf")
            break
        covers = point_to_curve_distance(hold, loop)  # the held-out path lies on the settled loop
        on = np.min([point_to_curve_distance(loop, r) for r in refs], axis=0)  # the loop lies on the shape
        mean_rel = max(mean_rel, 0.5 * (covers.mean() + on.mean()) / diag)
        haus_rel = max(haus_rel, max(covers.max(), on.max()) / diag)
    failed = []
    if verify_grid:
        report = verify(system, grid=int(verify_grid), basin=int(verify_basin), n_rays=24, ray_points=100,
                        t_max=t_max, dt=dt)
        failed = report.failed
    pen = penalty * len(failed)
    score = mean_rel + 0.25 * haus_rel + pen
    return {"score": float(score), "mean_rel": float(mean_rel), "hausdorff_rel": float(haus_rel),
            "penalty": float(pen), "failed": failed}


def default_params() -> dict:
    """The estimator's defaults for the searched hyperparameters (the first trial of every new study)."""
    params = PeriodicDS().get_params()
    return {name: params[name] for name in SEARCH_SPACE}


def suggest_params(trial) -> dict:
    """Draw one point of :data:`SEARCH_SPACE` from an Optuna trial."""
    out = {}
    for name, (kind, spec) in SEARCH_SPACE.items():
        if kind == "log":
            out[name] = trial.suggest_float(name, spec[0], spec[1], log=True)
        else:
            out[name] = trial.suggest_categorical(name, list(spec))
    return out


# --------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------


def resolve_storage(storage=None, *, heartbeat: float | None = HEARTBEAT_INTERVAL,
                    stale_after: float | None = STALE_AFTER):
    """An Optuna storage from ``None``, a path, a URL, ``"memory"`` or a storage object.

    ``None`` is the SQLite file ``periodic_ds_tune.db`` in the current
    folder; a path without ``://`` is an SQLite file; SQLite URLs get a 60 s
    lock timeout so that several processes can share the file.  Any other
    URL (``postgresql+psycopg://user:password@host/database``, ...) is
    passed to SQLAlchemy, which needs that database's driver (psycopg 3 for
    ``postgresql+psycopg://``; a plain ``postgresql://`` uses SQLAlchemy's
    default driver, psycopg 3 from SQLAlchemy 2.1 and psycopg2 before).
    Creating the tables of an empty database is retried (five tries), as
    workers started together race to create them.

    Database storages (files and URLs) keep a heartbeat of running trials
    every ``heartbeat`` seconds (whole seconds, at least 1; ``None`` or 0:
    none), and a RUNNING trial whose last heartbeat is older than
    ``stale_after`` seconds (default :data:`STALE_AFTER`, at least
    ``heartbeat``) is failed by :func:`fail_stale_trials` and its parameters
    queued once more (Optuna's ``RetryHeartbeatStaleTrialCallback``).  Storage
    objects and ``"memory"`` are returned as they are.

    Returns
    -------
    storage : optuna.storages.BaseStorage
    description : str
        The URL (or ``"memory"``).
    """
    optuna = _optuna()

    if isinstance(storage, optuna.storages.BaseStorage):
        return storage, type(storage).__name__
    if storage in ("memory", ":memory:"):
        return optuna.storages.InMemoryStorage(), "memory"
    url = str(storage if storage is not None else DEFAULT_DB)
    if "://" not in url:
        path = Path(url).expanduser().resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        url = f"sqlite:///{path}"
    kw = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    beat = {}
    with warnings.catch_warnings():  # the heartbeat is "experimental" in Optuna
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if heartbeat:
            interval = max(1, int(np.ceil(float(heartbeat))))
            grace = max(interval, int(np.ceil(float(STALE_AFTER if stale_after is None else stale_after))))
            beat = {"heartbeat_interval": interval, "grace_period": grace}
            if hasattr(optuna.storages, "RetryHeartbeatStaleTrialCallback"):  # Optuna >= 4.9
                beat["heartbeat_stale_trial_callback"] = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1)
            else:
                beat["failed_trial_callback"] = optuna.storages.RetryFailedTrialCallback(max_retry=1)
        return _rdb_storage(url, kw, beat), url


def _rdb_storage(url, engine_kwargs, beat, tries=5):
    """``RDBStorage(url)``, retried: workers starting at once on an empty database race to create its tables."""
    optuna = _optuna()

    for k in range(tries):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs, **beat)
        except ImportError:  # no driver for this database: no retry helps
            raise
        except Exception:  # noqa: BLE001 - a duplicate table or type created by another worker meanwhile, ...
            if k == tries - 1:
                raise
            time.sleep(0.5 * (k + 1))


def fail_stale_trials(study) -> list:
    """Mark the study's RUNNING trials whose worker stopped beating as FAIL.

    Returns the numbers of the trials that were RUNNING before the call and
    are FAIL after it.

    Only storages with a heartbeat (see :func:`resolve_storage`) have stale
    trials; for others this returns ``[]``.  A failed stale trial's
    parameters are queued again (once), so the next trial of any worker
    runs them.  Safe to call from several workers at once: each trial is
    failed by one of them.
    """
    optuna = _optuna()

    before = {t.number for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    return sorted(t.number for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,))
                  if t.number in before)


def _create_study(name, storage, sampler, pruner, tries=5):
    optuna = _optuna()

    for k in range(tries):  # two workers creating the same study/schema at once may race
        try:
            return optuna.create_study(study_name=name, storage=storage, sampler=sampler, pruner=pruner,
                                       direction="minimize", load_if_exists=True)
        except Exception:  # noqa: BLE001 - DuplicatedStudyError, sqlite "database is locked", ...
            if k == tries - 1:
                raise
            time.sleep(0.5 * (k + 1))


def tune(demonstrations, *, n_trials: int = 30, storage=None, study_name: str = "periodic-ds",
         timeout: float | None = None, random_state: int | None = 0, n_jobs: int = 1, base_params=None,
         epochs: int = 1000, holdout_fraction: float | None = None, prune: bool = True,
         verify_grid: int = 60, verify_basin: int = 4, penalty: float = 0.05, t_max: float | None = None,
         dt: float | None = None, show_progress: bool = False, until_complete: int | None = None,
         heartbeat: float | None = HEARTBEAT_INTERVAL, stale_after: float | None = STALE_AFTER) -> TuneResult:
    """Search PeriodicDS hyperparameters that reproduce a held-out loop best.

    Parameters
    ----------
    demonstrations : Demonstration, list of Demonstration, or ndarray (n, 2)
        Each is split by :func:`split_holdout` (fit on the first part, score
        on the held-out tail).
    n_trials : int, default 30
        Trials run by *this* call (other workers add their own).
    storage : str, path, optuna storage or None
        See :func:`resolve_storage`; default the SQLite file
        ``periodic_ds_tune.db`` in the current folder.  ``"memory"`` keeps
        the study in this process.
    study_name : str
        Trials of earlier calls and other processes with the same storage
        and name are part of the study (``load_if_exists``).
    timeout : float, optional
        Stop starting trials after this many seconds.
    random_state : int or None, default 0
        Seed of the TPE sampler and of every fit.  Give each parallel worker
        its own seed (or None), else they draw the same points.
    n_jobs : int, default 1
        Threads of this process (Optuna's ``n_jobs``); prefer processes.
    base_params : dict, optional
        Fixed PeriodicDS parameters, over :data:`DEFAULT_BASE` (e.g.
        ``{"gp_max_points": 150}``); tuned ones take precedence.
    epochs : int, default 1000
        Adam epochs of each trial's fit.
    holdout_fraction : float, optional
        See :func:`split_holdout`.
    prune : bool, default True
        Let the MedianPruner stop unpromising trials at the intermediate
        steps (see the module notes).
    verify_grid, verify_basin, penalty, t_max, dt
        See :func:`holdout_score`.
    show_progress : bool
        Optuna's progress bar.
    until_complete : int, optional
        Stop once the whole study (every worker) holds this many COMPLETE
        trials; none are run when it already does.  ``n_trials`` still caps
        this call.  With several workers the study may end a few trials over
        (those already running finish).  This is how an interrupted study is
        resumed to its target.
    heartbeat, stale_after : float or None
        See :func:`resolve_storage` (database storages only).  On start,
        trials of dead workers are failed and their parameters queued again
        (:func:`fail_stale_trials`); Optuna repeats that before every trial.

    Returns
    -------
    TuneResult
        Best parameters of the whole study (all workers so far).

    Raises
    ------
    DemonstrationError
        Demonstrations too short to hold out a loop.
    TuningError
        No trial of the study has completed.
    """
    optuna = _optuna()

    demos = as_demonstrations(demonstrations, "tune", dim=2)
    splits = [split_holdout(d, holdout_fraction) for d in demos]
    train = [s[0] for s in splits]
    holdouts = [s[1] for s in splits]
    base = {**DEFAULT_BASE, **(base_params or {})}
    base.setdefault("random_state", 0 if random_state is None else int(random_state))
    store, url = resolve_storage(storage, heartbeat=heartbeat, stale_after=stale_after)
    sampler = optuna.samplers.TPESampler(seed=random_state, n_startup_trials=min(5, max(1, n_trials)))
    pruner = optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=0) if prune else \
        optuna.pruners.NopPruner()
    study = _create_study(study_name, store, sampler, pruner)
    fail_stale_trials(study)
    n_run = int(n_trials)
    callbacks = []
    if until_complete is not None:
        n_done = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))
        if n_done >= int(until_complete):
            n_run = 0
        callbacks.append(optuna.study.MaxTrialsCallback(int(until_complete),
                                                        states=(optuna.trial.TrialState.COMPLETE,)))
    if not study.trials:  # the first trial of a new study is the library's defaults, so tuning can only match or gain
        defaults = default_params()
        study.enqueue_trial(defaults, skip_if_exists=True)
    worker = f"{socket.gethostname()}:{os.getpid()}"
    score_kw = dict(verify_grid=verify_grid, verify_basin=verify_basin, penalty=penalty)

    def objective(trial):
        params = {**base, **suggest_params(trial), "level": 1.0}
        trial.set_user_attr("worker", worker)
        trial.set_user_attr("fixed_params", {k: v for k, v in params.items() if k not in SEARCH_SPACE})
        try:
            with warnings.catch_warnings(record=True) as rec:
                warnings.simplefilter("always")
                try:
                    model = PeriodicDS(**{**params, "epochs": int(epochs)}).fit(train)
                    # step 0: the geometric validation of the trained V (free: no rollout)
                    _report(trial, model.training_["score"], 0, prune)
                    # step 1: held-out accuracy (one rollout per held-out loop)
                    acc = holdout_score(model, holdouts, t_max=t_max, dt=dt, verify_grid=0)
                    _report(trial, acc["score"], 1, prune)
                    # step 2: plus the verify penalties (grid and basin rollouts)
                    res = holdout_score(model, holdouts, t_max=t_max, dt=dt, **score_kw)
                finally:
                    seen = _warning_lines(rec)
                    if seen:
                        trial.set_user_attr("warnings", seen)
        except TRIAL_ERRORS as exc:
            trial.set_user_attr("error", f"{type(exc).__name__}: {exc}"[:500])
            raise
        if not np.isfinite(res["score"]):
            trial.set_user_attr("error", "non-finite score (the rollout diverged)")
            raise RuntimeError("non-finite held-out score")
        for k in ("mean_rel", "hausdorff_rel", "penalty", "failed"):
            trial.set_user_attr(k, res[k])
        return res["score"]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if n_run:
            study.optimize(objective, n_trials=n_run, timeout=timeout, n_jobs=int(n_jobs), catch=TRIAL_ERRORS,
                           callbacks=callbacks, show_progress_bar=show_progress)
    return _result(study, url, base)


def fit_tuned(demonstrations, estimator: PeriodicDS | None = None, *, n_trials: int = 20,
              random_state: int | None = None, **tune_kw) -> PeriodicDS:
    """Tune, then fit: the estimator's searched hyperparameters chosen by :func:`tune`, on all the data.

    The search runs in memory with one training per trial and half the
    estimator's epochs (at least 100), its other hyperparameters fixed; the
    returned estimator is a clone of ``estimator`` (default
    ``PeriodicDS()``) with the best values (and ``level = 1``), fitted to
    ``demonstrations``.  ``tuning_`` on it summarises the
    search.  The estimator itself is never modified.
    """
    base = PeriodicDS() if estimator is None else estimator
    fixed = {k: v for k, v in base.get_params().items() if k not in SEARCH_SPACE and k not in ("epochs", "verbose",
                                                                                               "level")}
    res = tune(demonstrations, n_trials=int(n_trials), storage="memory", random_state=random_state,
               epochs=max(100, int(base.epochs) // 2), base_params={**fixed, "n_init": 1}, **tune_kw)
    model = clone(base).set_params(level=1.0, **{k: res.best_params[k] for k in SEARCH_SPACE})
    model.fit(demonstrations)
    model.tuning_ = {k: v for k, v in res.to_dict().items() if k != "trials"}
    return model


def _report(trial, value, step, prune):
    optuna = _optuna()

    value = float(value)
    if not np.isfinite(value):
        raise RuntimeError(f"non-finite intermediate score at step {step}")
    trial.report(value, step)
    if prune and trial.should_prune():
        raise optuna.TrialPruned(f"intermediate score {value:.4g} at step {step} worse than the median")


def _warning_lines(rec) -> list:
    out = []
    for w in rec:
        line = f"{w.category.__name__}: {str(w.message)[:200]}"
        if line not in out and "ConvergenceWarning" not in line:
            out.append(line)
    return out[:5]


def _result(study, url, base) -> TuneResult:
    optuna = _optuna()

    S = optuna.trial.TrialState
    trials = study.get_trials(deepcopy=False)
    rows = [{"number": t.number, "state": t.state.name, "value": t.value, "params": dict(t.params),
             "worker": t.user_attrs.get("worker"), "error": t.user_attrs.get("error") or t.system_attrs.get(
                 "fail_reason"), "mean_rel": t.user_attrs.get("mean_rel"),
             "hausdorff_rel": t.user_attrs.get("hausdorff_rel"), "failed": t.user_attrs.get("failed")}
            for t in trials]
    done = [t for t in trials if t.state == S.COMPLETE]
    counts = {s: sum(t.state == s for t in trials) for s in (S.COMPLETE, S.PRUNED, S.FAIL)}
    if not done:
        errors = sorted({r["error"] for r in rows if r["error"]})
        raise TuningError(f"no trial of study {study.study_name!r} completed ({counts[S.PRUNED]} pruned, "
                          f"{counts[S.FAIL]} failed); errors: {errors[:5]}")
    best = min(done, key=lambda t: t.value)
    fixed = best.user_attrs.get("fixed_params", base)
    params = {**fixed, **best.params, "level": 1.0}
    params.pop("epochs", None)
    metrics = {k: best.user_attrs.get(k) for k in ("mean_rel", "hausdorff_rel", "penalty", "failed")}
    return TuneResult(best_params=params, best_value=float(best.value), best_trial=best.number,
                      best_metrics=metrics, study_name=study.study_name, storage=url,
                      n_complete=counts[S.COMPLETE], n_pruned=counts[S.PRUNED], n_failed=counts[S.FAIL],
                      trials=rows)


# --------------------------------------------------------------------------
# worker entry point: python -m periodic_ds.tuning
# --------------------------------------------------------------------------


def main(argv=None) -> int:
    """Run trials of a study from the command line (one worker); returns the exit code.

    ``python -m periodic_ds.tuning --data NAME --storage URL --study NAME
    --trials N [--epochs E] [--seed S] [--timeout T] [--base JSON]
    [--until-complete N] [--heartbeat S] [--stale-after S] [--output FILE]
    [--worker]``.  Exit code 0 when the study has a completed
    trial, 2 on bad data or when none completed.
    """
    import argparse

    p = argparse.ArgumentParser(prog="python -m periodic_ds.tuning", description=main.__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="dataset name, file, 'synthetic' or 'synthetic:KIND'")
    p.add_argument("--storage", default=None, help="Optuna storage URL or SQLite path")
    p.add_argument("--study", default="periodic-ds", help="study name")
    p.add_argument("--trials", type=int, default=10, help="trials run by this worker")
    p.add_argument("--epochs", type=int, default=1000)
    p.add_argument("--seed", type=int, default=None, help="sampler seed (give each worker its own)")
    p.add_argument("--timeout", type=float, default=None)
    p.add_argument("--base", default="{}", help="JSON of fixed PeriodicDS parameters")
    p.add_argument("--verify-grid", type=int, default=60)
    p.add_argument("--verify-basin", type=int, default=4)
    p.add_argument("--no-prune", action="store_true")
    p.add_argument("--until-complete", type=int, default=None,
                   help="stop once the study (all workers) has this many complete trials")
    p.add_argument("--heartbeat", type=float, default=HEARTBEAT_INTERVAL,
                   help="seconds between heartbeats of a running trial (0: none)")
    p.add_argument("--stale-after", type=float, default=STALE_AFTER,
                   help="seconds without a heartbeat after which a RUNNING trial is failed and retried")
    p.add_argument("--output", default=None, help="write the best parameters (JSON) here")
    p.add_argument("--worker", action="store_true", help="only print one summary line")
    a = p.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    import torch

    torch.set_num_threads(int(os.environ.get("PERIODIC_DS_THREADS", "1")))
    try:
        demos = load_demonstrations(a.data)
        res = tune(demos, n_trials=a.trials, storage=a.storage, study_name=a.study, timeout=a.timeout,
                   random_state=a.seed, base_params=json.loads(a.base), epochs=a.epochs, prune=not a.no_prune,
                   verify_grid=a.verify_grid, verify_basin=a.verify_basin, until_complete=a.until_complete,
                   heartbeat=a.heartbeat, stale_after=a.stale_after)
    except (DemonstrationError, TuningError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    if a.output:
        res.save(a.output)
    print(f"worker {socket.gethostname()}:{os.getpid()} done; study {res.study_name!r}: "
          f"{res.n_complete} complete, {res.n_pruned} pruned, {res.n_failed} failed; "
          f"best {res.best_value:.4g} (trial {res.best_trial})")
    if not a.worker:
        print(json.dumps(res.best_params, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

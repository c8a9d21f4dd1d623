"""``PeriodicDS``: the estimator that learns a :class:`~periodic_ds.system.PeriodicSystem` from demonstrations."""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Sequence

import numpy as np
import torch
from sklearn.base import BaseEstimator
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from .._backend import DEFAULT_BACKEND
from .._progress import Stages
from ..datasets import Demonstration, as_demonstrations, bound_speeds, demonstration_period
from ..energy import EnergyTrainingSet, FlowEnergy, NeumEnergy, shape_targets, train_energy, train_flow
from ..errors import DemonstrationError, ModelFileError, NotFittedError
from ..evaluation import CORE_LIMITS
from ..runtime import announce_first_compile
from ..system import TANGENTIAL_MODES, PeriodicSystem
from ..verify import quick_check
from . import _steps as steps
from ._parallel import effective_jobs, first_accepted
from ._screen import screen

__all__ = ["PeriodicDS", "missed_checks"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32}
_KIND_NAMES = {"flow": "flow energy", "neum": "paper's energy"}  # as the console names the energies
#: fitted quantities read through to the system: estimator attribute -> system attribute
_FORWARDED = {"center_": "center", "level_": "level", "max_speed_": "max_speed", "energy_": "energy_model",
              "gp_": "gp", "tracker_": "tracker", "offset_": "offset", "scale_": "scale",
              "n_features_in_": "n_features", "frame_origin_": "frame_origin", "frame_basis_": "frame_basis",
              "orientation_": "orientation", "speed_gain_": "speed_gain", "dt_": "dt", "laps_": "laps",
              "period_": "period", "demonstration_clock": "demonstration_clock",
              "demonstration_clocks": "demonstration_clocks"}


class PeriodicDS(BaseEstimator):
    """Learn an autonomous dynamical system that converges onto a demonstrated loop.

    ``fit`` builds a frozen :class:`~periodic_ds.system.PeriodicSystem`
    (``system_``): ``ẋ = o(x) + u(x)`` with ``o`` a GP fit of the
    demonstrated velocities and ``u`` the minimum-norm correction that makes
    ``V̇ = −(d/c)(V − c)`` (paper eqs. 10–15), so ``V → c`` and the state
    settles on the learned level set ``V = c`` (eqs. 1–7).  Demonstrations
    in more than two dimensions are split into a periodic pair ``p`` (the
    plane ``plane``) and tracked coordinates ``z ≈ f(p)`` driven by
    ``ż = −k (z − f(p)) + ∇f(p)·ṗ`` (eq. 16).  The methods of the system
    (``velocity``, ``energy``, ``rollout``, …) are available on the
    estimator.  Choices beyond the paper are explained in ``docs/design.md``.

    Parameters
    ----------
    level : float, default=1.0
        The level ``c`` of the loop.
    rate : float or None, default=None
        ``d`` of eq. 11 (``d/c`` is the convergence rate of ``V``, 1/s);
        None: ``max(convergence × 2π / T, min_rate)`` with ``T`` the
        demonstrated period.
    convergence : float, default=12.0
        The default rate per radian of the loop's phase: ``V − c`` shrinks
        by ``e`` while the phase advances ``1/convergence`` rad, so a push
        comes back in the same share of a lap whatever the motion's tempo,
        as a DMP's spring–damper scales with its ``τ`` (docs/design.md,
        section 2.24).  Used when ``rate`` is None.
    min_rate : float, default=0.0
        A floor on the default rate (1/s; 0: none): a slow motion's push
        then comes back with a time constant of at most ``1/min_rate`` s, as
        a robot's tracking servo pulls a clock-driven reference back at a
        fixed gain whatever the tempo.  Off by default: at 12 /s the
        correction stops fitting under the speed bound near two datasets'
        loops (section 2.24).  Used when ``rate`` is None.
    gamma : float, default=1.5
        ``γ`` of eq. 5.  It and ``mu1``–``mu3`` weigh the paper's energy's loss;
        the flow has its own (:func:`~periodic_ds.energy.curve_loss`).
    mu1, mu2 : float, default=0.3, 0.001
        Weights of ``J_c + J_t`` and of the weight penalty (eq. 7).
    mu3 : float, default=1.0
        Weight of the shape term ``J_s``; ``0`` is the paper's loss.
    epochs : int or None, default=None
        Adam steps of each training; None: 2000 for the paper's energy, and
        for the flow a budget of 3000 that its stopping rule usually ends
        well before (:func:`~periodic_ds.energy.train_flow`).
    lr : float or None, default=None
        Adam's learning rate; None: 0.01 for the paper's energy, 0.02 for
        the flow.
    width : int, default=10
        Hidden width of the four networks.
    eta : float, default=0.1
        ``η`` of eq. 1, in normalised units.
    energy_type : {"auto", "flow", "neum"}, default="auto"
        The energy: the paper's (eqs. 1–3, :class:`~periodic_ds.energy.NeumEnergy`,
        with ``width``, ``eta``, ``mu3``, ``use_trend``), or a radial energy
        behind a learned diffeomorphism (:class:`~periodic_ds.energy.FlowEnergy`,
        ``flow_layers`` spline couplings of ``flow_knots`` intervals), which has no critical
        point but its centre by construction (docs/design.md, section 2.17).
        ``"auto"`` (the default) alternates them over the restarts, the flow
        first: a shape the flow fits is certified by construction, and one it
        does not fit (a thin, deeply concave loop) gets the paper's energy as
        the next candidate.  In every case the first candidate that passes
        both validations ends the restarts.
    flow_layers, flow_knots : int, default=8, 48
    flow_smoothing : float, default=1e-4
        Weight of the flow's spline roughness in its loss (P-spline penalty,
        :meth:`~periodic_ds.energy.FlowEnergy.roughness`).
    flow_shape : float, default=0.3
        Weight of the flow's shape term: the radius of ``V`` asked to grow
        with the signed distance to the demonstration, so that ``−∇V``
        leads to the nearest part of the loop
        (:func:`~periodic_ds.energy.shape_targets`); ``0``: none.
    flow_tol : float or None, default=0.01
        The flow training's stopping rule: a stage ends when its loss fell by
        less than this fraction over the last 100 steps
        (:data:`periodic_ds.energy._flow_train.STOPPING`); None runs the
        whole ``epochs`` budget.
    use_trend : bool, default=True
        Include ``J_t``.
    learn_center : bool, default=True
        Learn ``x_c`` (``False`` keeps the initial centre).
    center_init : {"auto", "inner", "geodesic", "centroid", "mean"} or array-like of shape (D,)
        Initial centre (see :func:`periodic_ds.fit.initial_center`); "auto"
        starts the flow energy at the interior's geodesic middle and the
        paper's energy where the loop is most star-shaped.
    tangential : {"phase", "speed", "floor", "none"}, default="phase"
        What moves the state along the level set: the demonstrated phase
        rate ``ω(φ)`` along the settled loop (docs/design.md, section 2.9;
        falls back to "speed", with the reason in ``training_``, when the
        loop does not settle), the demonstrated speed (calibrated to the
        demonstrated period), at least that speed, or the paper's ``o(x)``
        alone.  The normal component, hence eq. 15, is the same in all four.
    tangent_band : float, default=0.03
        Under the phase law, the speed along the level set fades with the
        distance ``d`` to the loop as ``δ² / (δ² + d²)``, ``δ`` =
        ``tangent_band`` × the demonstration's diagonal, so that a state far
        from the loop heads for it rather than travelling along a distant
        level set (no detours; docs/design.md, section 2.9).  ``0``: no fade.
    speed_factor : float, default=2.0
        Speed bound = ``speed_factor`` × the largest demonstrated speed, from a
        Savitzky-Golay derivative of the positions where the velocities were
        estimated (:func:`periodic_ds.datasets.bound_speeds`).
    gp_max_points : int, default=400
        Subsample size of the GP of ``o(x)``.
    n_init : int, default=5
        Most trainings of ``V`` from new random weights; each is checked by
        rollouts and by :func:`periodic_ds.verify.quick_check`.  The first
        that passes both ends the restarts; if none does, the best is kept
        (``training_``).  ``1``: no rollout check.
    n_jobs : int, default=1
        Candidates trained at once, in forked processes (Linux; ``-1``: one
        per core; at most the cores).  The kept model is the one ``n_jobs=1``
        keeps; only the wall time changes.  One by default: the first
        candidate nearly always passes, and a second one trained beside it
        would only take a core from the rest of the machine.
    band : float, default=0.05
        Offset of the points inside/outside the loop used by ``J_s``
        (normalised units: the RMS radius is 1).
    plane : "pca" or pair of int, default="pca"
        The periodic pair of a demonstration with more than two dimensions:
        the plane of largest spread, or those two coordinates.
    track_gain : float, default=5.0
        ``k`` of eq. 16 (1/s), and of the orientation of a pose skill
        (demonstrations with ``orientations``: ``system_.attitude``, docs/design.md,
        "Pose skills").
    track_max_points : int, default=1500
        Subsample size of the tracker's GP ``f`` (band copies included).
    track_band : float, default=0.03
        ``f`` is also fitted to the demonstrated heights copied to ``±track_band``
        along the path's planar normal (normalised units); ``0``: the samples only.
    laps : {"auto", "all", "medoid"}, default="auto"
        Learn from every sample, or from the medoid lap; "auto" is "medoid"
        with tracked coordinates, "all" for planar data.
    trim : bool, default=True
        Drop off-loop lead-ins and tails (``datasets.loop_span``; ``training_["screening"]``, design.md 2.27).
    dtype : {"float32", "float64"}, default="float32"
        Precision of the training of the paper's energy (the flow trains in
        float64); the system evaluates in float64.
    random_state : int or None
    verbose : bool
        Progress bar while learning ``V``.

    Attributes
    ----------
    system_ : PeriodicSystem
        The fitted system.  ``center_``, ``level_``, ``max_speed_``,
        ``energy_``, ``gp_``, ``tracker_``, ``offset_``, ``scale_``,
        ``n_features_in_``, ``frame_origin_``, ``frame_basis_``,
        ``orientation_``, ``speed_gain_``, ``dt_``, ``laps_`` and ``period_``
        read its fields; ``demonstration_clock`` (the first recording's own
        clock, the ``phase_reference`` of a replay in step with it) and
        ``demonstration_clocks`` its properties (docs/design.md, section 2.29).
    demonstrations_ : list of ndarray (n_k, D)
        The demonstrated positions learned from (user units).
    training_ : dict
        Loss terms of the kept training and its validation scores;
        ``attempt_energies`` (the energy of each training), ``attempt_misses`` (the checks
        each missed, in words; ``""``: none), ``kept_attempt`` and ``energy`` (the kept one's).
    fit_times_ : dict
        Seconds: ``original_system_s``, ``energy_s`` and ``validation_s`` (one
        entry per training).
    loss_history_ : ndarray
    """

    def __init__(self, level=1.0, rate=None, convergence=12.0, min_rate=0.0, gamma=1.5, mu1=0.3, mu2=1e-3, mu3=1.0,
                 epochs=None, lr=None, width=10, eta=0.1, energy_type="auto", flow_layers=8, flow_knots=48,
                 flow_smoothing=1e-4, flow_shape=0.3, flow_tol=0.01, use_trend=True, learn_center=True,
                 center_init="auto", tangential="phase", tangent_band=0.03, speed_factor=2.0, gp_max_points=400,
                 n_init=5, band=0.05, plane="pca", track_gain=5.0, track_max_points=1500, track_band=0.03,
                 laps="auto", trim=True, dtype="float32", n_jobs=1, random_state=None, verbose=False):
        self.level = level
        self.rate = rate
        self.convergence = convergence
        self.min_rate = min_rate
        self.gamma = gamma
        self.mu1 = mu1
        self.mu2 = mu2
        self.mu3 = mu3
        self.epochs = epochs
        self.lr = lr
        self.width = width
        self.eta = eta
        self.energy_type = energy_type
        self.flow_layers = flow_layers
        self.flow_knots = flow_knots
        self.flow_smoothing = flow_smoothing
        self.flow_shape = flow_shape
        self.flow_tol = flow_tol
        self.use_trend = use_trend
        self.learn_center = learn_center
        self.center_init = center_init
        self.tangential = tangential
        self.tangent_band = tangent_band
        self.speed_factor = speed_factor
        self.gp_max_points = gp_max_points
        self.n_init = n_init
        self.band = band
        self.plane = plane
        self.track_gain = track_gain
        self.track_max_points = track_max_points
        self.track_band = track_band
        self.laps = laps
        self.trim = trim
        self.dtype = dtype
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    # ------------------------------------------------------------------ fit
    def fit(self, demonstrations: Demonstration | Sequence[Demonstration] | np.ndarray, y=None) -> PeriodicDS:
        """Learn the system from one or several demonstrations of one skill.

        Parameters
        ----------
        demonstrations : Demonstration, list of Demonstration, or ndarray (n, D)
            ``D ≥ 2`` (an array is taken as positions sampled at ``dt = 0.02``).
        y : None
            Must be None (scikit-learn's signature; the targets are the demonstrations' velocities).

        Returns
        -------
        self
        """
        with threadpool_limits(1, user_api="blas"):  # small matrices: BLAS threads only contend (and fork badly)
            return self._fit(demonstrations, y)

    def _fit(self, demonstrations, y) -> PeriodicDS:
        if y is not None:
            raise ValueError("fit(X, y): y must be None (it is not used); the velocities come from the positions and "
                             "their time stamps (or pass Demonstration(positions, velocities, dt=...))")
        _check_params(self)
        demos = as_demonstrations(demonstrations, type(self).__name__)
        dim = demos[0].dim
        if dim < 2:
            raise DemonstrationError(f"{type(self).__name__} needs demonstrations of at least 2 dimensions, "
                                     f"got {dim}-D")
        demos, screening = screen(demos, self.plane, trim=self.trim)  # closing loops, without lead-ins
        pos = [np.asarray(d.positions, float) for d in demos]
        vel = [np.asarray(d.velocities, float) for d in demos]
        speeds = [bound_speeds(d) for d in demos]
        origin, basis = steps.frame(np.concatenate(pos), self.plane)
        ys = [(p - origin) @ basis for p in pos]
        mode = self.laps if self.laps != "auto" else ("medoid" if dim > 2 else "all")
        keep, laps = steps.select_laps(ys, mode)
        recordings = list(pos)  # every lap: the timing is learned from all of them, whichever lap the shape uses
        pos, vel, ys, speeds = ([a[j][s] for j, s in keep] for a in (pos, vel, ys, speeds))
        dt = float(np.median([demos[j].dt for j, _ in keep]))
        offset, scale, npos, nvel = steps.normalise(ys, [v @ basis for v in vel])
        quats = _orientations(demos, keep)

        t0 = time.perf_counter()
        gp, tracker = steps.fit_fields(npos, nvel, [y[:, 2:] for y in ys], gp_max_points=self.gp_max_points,
                                       track_max_points=self.track_max_points, track_band=self.track_band,
                                       random_state=self.random_state)
        attitude = None if quats is None else steps.fit_attitude(
            npos, quats, dt, gain=float(self.track_gain), speed_factor=float(self.speed_factor),
            max_points=self.track_max_points, band=self.track_band, random_state=self.random_state)
        timings = {"original_system_s": time.perf_counter() - t0, "energy_s": [], "validation_s": []}
        lap = (laps["start"], laps["stop"]) if laps["mode"] == "medoid" else None
        period, measured = demonstration_period(pos, dt, lap=lap, plane=ys[0][:, :2])
        base = dict(gp=gp, tracker=tracker, offset=offset, scale=scale, frame_origin=origin, frame_basis=basis,
                    level=float(self.level), rate=self._rate(period), tangential=self.tangential,
                    max_speed=float(self.speed_factor * np.concatenate(speeds).max()),
                    speed_gain=1.0, track_gain=float(self.track_gain), demonstrations=pos, dt=dt, period=period,
                    period_measured=measured, laps=laps, attitude=attitude, tangent_band=float(self.tangent_band))

        def to_normalised(c):
            c = np.asarray(c, float).reshape(-1)
            if c.shape != (dim,) or not np.all(np.isfinite(c)):
                raise ValueError(f"center_init must be a finite point of shape ({dim},), got {self.center_init!r}")
            return (((c - origin) @ basis)[:2] - offset) / scale

        kinds = [steps.energy_schedule(self.energy_type, k) for k in range(self.n_init)]
        prepared = {}

        def prepare(kind):  # each kind's centre and training set, when a candidate of that kind first needs them
            if kind not in prepared:
                c0 = steps.initial_center(self.center_init, npos, to_normalised, kind)
                # the paper's energy's J_s rays start at its centre; the flow uses the set for checks only
                neum = kind == "neum"
                data = EnergyTrainingSet.build(npos, nvel, center=c0 if neum else None, band=self.band,
                                               dtype=_DTYPES[self.dtype] if neum else torch.float64)
                flow = None if neum else {"phases": steps.flow_phases(npos, data.x.double().numpy()),
                                          "shape": shape_targets(npos)}
                prepared[kind] = c0, data, flow
            return prepared[kind]

        rng = np.random.default_rng(self.random_state)
        seeds = [int(rng.integers(2**31)) for _ in range(self.n_init)]  # drawn first: the same with any n_jobs
        jobs = effective_jobs(self.n_jobs, self.n_init)

        def make(k):  # in parallel, each child's bars are relayed to this process (fit._parallel)
            torch.manual_seed(seeds[k])
            c0, data, flow = prepare(kinds[k])
            return _candidate(self, data, flow, c0, base, k, kinds[k], recordings, self.verbose)

        def key(result):  # rollouts first, then the grid checks (spurious critical points the starts missed)
            terms = result[1]
            return float(terms["score"]), not terms.get("quick_check_passed", True), float(terms.get("quality", 0))

        def passes(result):  # rollouts within the restarts' limits or the core check's, and the grid checks
            terms = result[1]
            rollouts = float(terms["score"]) == 0.0 or bool(terms.get("within_core", False))
            return rollouts and bool(terms.get("quick_check_passed", True))

        misses = []  # the checks each candidate missed, in words

        def report_progress(k, result):
            misses.append("" if passes(result) else missed_checks(result[1], result[2]))
            _say(self.verbose and misses[-1], f"candidate {k + 1}/{self.n_init} ({_KIND_NAMES[kinds[k]]}) missed the "
                 f"{misses[-1]}; " + ("the next is training" if k + 1 < self.n_init else "no candidate is left"))

        announce_first_compile()  # here, once: not in each child, and not under a progress bar
        results = first_accepted(make, self.n_init, jobs, passes, on_result=report_progress)  # first to pass ends it
        for _, _, _, seconds in results:
            timings["energy_s"].append(seconds[0])
            timings["validation_s"] += [] if seconds[1] is None else [seconds[1]]
        scores, kinds = [float(r[1]["score"]) for r in results], kinds[:len(results)]
        kept = len(results) - 1 if passes(results[-1]) else min(range(len(results)), key=lambda k: key(results[k]))
        system, terms, report, _ = results[kept]
        system, clock = steps.recording_clock(system, recordings, [d.dt for d in demos])
        terms.update(clock)
        report = quick_check(system) if report is None else report
        self.system_ = system
        self.demonstrations_ = list(system.demonstrations)
        self.training_ = {k: v for k, v in terms.items() if k != "history"}
        self.training_.update(attempts=len(scores), attempt_scores=scores, quick_check=report.summary(),
                              attempt_energies=kinds, kept_attempt=kept, energy=kinds[kept], attempt_misses=misses,
                              screening=screening)
        _say(self.verbose and any(misses), _kept(kept, self.n_init, kinds[kept], misses, len(results)))
        self.fit_times_ = timings
        self.loss_history_ = terms["history"]
        _warn(report, terms, kinds)
        return self

    def _rate(self, period: float) -> float:
        """``d`` of eq. 11 (1/s): ``rate``, or ``max(convergence × 2π / period, min_rate)``."""
        if self.rate is not None:
            return float(self.rate)
        return max(float(self.convergence) * 2.0 * np.pi / float(period), float(self.min_rate))

    def _schedule(self, kind: str) -> tuple[int, float]:  # epochs and learning rate, or the energy's defaults
        return (int(self.epochs) if self.epochs is not None else (3000 if kind == "flow" else 2000),
                float(self.lr) if self.lr is not None else (0.02 if kind == "flow" else 0.01))

    # ----------------------------------------------------- fitted system
    def __getattr__(self, name):
        # only reached when normal lookup fails: before fit, or for the fitted quantities that live on the system
        if name in _FORWARDED or name == "system_":
            system = self.__dict__.get("system_")
            if system is None:
                raise NotFittedError(f"this {type(self).__name__} is not fitted yet: call fit(demonstrations) "
                                     "first")
            return getattr(system, _FORWARDED[name])
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def velocity(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """:meth:`PeriodicSystem.velocity`: ``(..., D) -> (..., D)``, finite and within ``max_speed_``."""
        return self.system_.velocity(x, backend)

    def feasible(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """:meth:`PeriodicSystem.feasible`: ``(..., D) -> (...)``."""
        return self.system_.feasible(x, backend)

    def energy(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """:meth:`PeriodicSystem.energy`: ``V(x)``, ``(..., D) -> (...)``."""
        return self.system_.energy(x, backend)

    def energy_gradient(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """:meth:`PeriodicSystem.energy_gradient`: ``∇V(x)``, ``(..., D) -> (..., D)``."""
        return self.system_.energy_gradient(x, backend)

    def nominal_velocity(self, x) -> np.ndarray:
        """:meth:`PeriodicSystem.nominal_velocity`: ``o(x)``, ``(..., D) -> (..., D)``."""
        return self.system_.nominal_velocity(x)

    def to_plane(self, x) -> np.ndarray:
        """:meth:`PeriodicSystem.to_plane`: ``(..., D) -> (..., 2)``."""
        return self.system_.to_plane(x)

    def from_plane(self, p, offset=0.0) -> np.ndarray:
        """:meth:`PeriodicSystem.from_plane`: ``(..., 2) -> (..., D)``."""
        return self.system_.from_plane(p, offset)

    def rollout(self, x0, t_max: float = 30.0, dt: float = 0.02, method: str = "rk4", progress=None,
                phase_reference=None) -> np.ndarray:
        """:meth:`PeriodicSystem.rollout`: ``(m, D) -> (m, n_steps + 1, D)`` (``phase_reference``: in step with it)."""
        return self.system_.rollout(x0, t_max=t_max, dt=dt, method=method, progress=progress,
                                    phase_reference=phase_reference)

    def transformed(self, scale: float = 1.0, rotation=None, offset=None, tempo: float = 1.0) -> PeriodicSystem:
        """:meth:`PeriodicSystem.transformed`: the fitted system moved, scaled, rotated, sped up: ``s R x(k t) + o``."""
        return self.system_.transformed(scale=scale, rotation=rotation, offset=offset, tempo=tempo)

    def export_c(self, path, *, prefix: str = "periodic_ds"):
        """:meth:`PeriodicSystem.export_c`: the whole law as one C99 file depending only on libm."""
        return self.system_.export_c(path, prefix=prefix)

    def controller(self, dt: float = 0.001, max_acceleration=None, max_angular_acceleration=None):
        """:meth:`PeriodicSystem.controller`: a stateful ``step(x_measured) -> velocity`` for a control loop."""
        return self.system_.controller(dt=dt, max_acceleration=max_acceleration,
                                       max_angular_acceleration=max_angular_acceleration)

    def forward(self, t, x: torch.Tensor) -> torch.Tensor:
        """:meth:`PeriodicSystem.forward`: the torch vector field ``(t, x (..., D)) -> ẋ (..., D)``."""
        return self.system_.forward(t, x)

    __call__ = forward

    # ---------------------------------------------------------------- I/O
    def save(self, path):
        """Write the fitted system, with these hyperparameters and ``training_``, to ``path`` (atomic)."""
        params = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.get_params().items()}
        return self.system_.save(path, params=params, training=self.training_)

    @classmethod
    def load(cls, path) -> PeriodicDS:
        """Read a file written by :meth:`save` (or :meth:`PeriodicSystem.save`).

        Raises
        ------
        periodic_ds.ModelFileError
            Missing, truncated, edited, foreign or newer-version file.
        """
        return _load(cls, path)


def _load(cls, path):
    """:meth:`PeriodicDS.load` (kept outside the class to keep it short)."""
    system, header = PeriodicSystem.read(path)
    for part in ("params", "training"):
        if not isinstance(header.get(part) or {}, dict):
            raise ModelFileError(f"{path}: the file's {part!r} record is a {type(header[part]).__name__}, not a "
                                 "mapping (file damaged or written by another program)")
    params = dict(header.get("params") or {})
    for retired in ("auto", "auto_trials", "flow_width"):  # tuning moved out; the network flow's width (0.2)
        params.pop(retired, None)
    known = set(cls().get_params())
    unknown = set(params) - known
    if unknown:
        raise ModelFileError(f"{path}: unknown hyperparameters {sorted(unknown)}")
    model = cls(**params)
    model.system_ = system
    model.demonstrations_ = list(system.demonstrations)
    model.training_ = dict(header.get("training") or {})
    return model


def _say(when, text: str) -> None:
    """A line of the fit's progress on stderr, above any progress bar, when ``when`` holds."""
    if when:
        tqdm.write(f"periodic-ds: {text}", file=sys.stderr)


def _kept(kept: int, n_init: int, kind: str, misses: list, n: int) -> str:
    """The console's line on the kept candidate."""
    why = (f"none of {n} passed, and it came closest (it missed the {misses[kept]})" if misses[kept]
           else "it passed the rollout check and the grid checks")
    return f"kept candidate {kept + 1}/{n_init} ({_KIND_NAMES[kind]}): {why}"


def missed_checks(terms, report=None) -> str:
    """Which of the fit's checks a candidate missed, in words, with the figures over their limits; ``""`` if none.

    A candidate passes when its rollouts are within the restarts' limits or
    the core check's (:data:`~periodic_ds.evaluation.CORE_LIMITS`), and the
    grid checks of :func:`~periodic_ds.verify.quick_check` pass; a miss is
    named by the core check's limits, the looser of the two, which it missed
    as well.  The console's progress and ``training_["attempt_misses"]`` say this.

    Parameters
    ----------
    terms : dict
        A candidate's record: the figures of
        :func:`~periodic_ds.fit.rollout_check` (``check_mean``, ``score``,
        ``within_core``, …) and ``quick_check_passed``; a check whose figures
        are missing was not run and is not missed.
    report : VerifyReport, optional
        The candidate's :func:`~periodic_ds.verify.quick_check` report: names
        the failed grid checks and their messages.

    Returns
    -------
    str
        E.g. ``"rollout check (settled loop worst distance 7.3% of the diagonal > 6%)"``.
    """
    parts = []  # with n_init=1 neither check runs: nothing is missed
    if "check_mean" in terms and not (float(terms["score"]) == 0.0 or terms.get("within_core", False)):
        over = [f"{label} {100 * terms[key]:.1f}% of the diagonal > {100 * CORE_LIMITS[limit]:g}%"
                for key, limit, label in (("check_mean", "loop_mean_rel", "settled loop mean distance"),
                                          ("check_worst", "loop_worst_rel", "settled loop worst distance"),
                                          ("check_coverage", "loop_coverage_worst_rel", "coverage worst distance"))
                if terms[key] > CORE_LIMITS[limit]]
        if terms["check_min_speed"] < terms.get("check_min_speed_limit", 0.0):
            over.append(f"min speed {terms['check_min_speed']:.2f} < {terms['check_min_speed_limit']:.2f} of the "
                        "demonstrated median")
        parts.append(f"rollout check ({'; '.join(over) or 'its rollouts did not settle'})")
    if not terms.get("quick_check_passed", True):
        failed = [] if report is None else [c for c in report.checks if not c.passed]
        parts.append("grid checks of quick_check" + (" (" + "; ".join(f"{c.name}: {c.message}" for c in failed) + ")"
                                                     if failed else ""))
    return " and the ".join(parts)




def _warn(report, terms, kinds):
    """One warning per real problem, each naming its remedy (``kinds``: the energy of each training, in order)."""
    n_trainings = len(kinds)
    if not report.passed:
        failed = [c for c in report.checks if not c.passed]
        remedy = "a larger n_init or more epochs gives the restarts more candidates"
        if terms.get("energy_kind") == "neum" and any(c.name == "critical_points" for c in failed):
            tried = kinds.count("flow")
            remedy = ("energy_type='flow' has no spurious critical point by construction" if not tried else
                      f"the {tried} flow candidate(s) tried here (no spurious critical point by construction) "
                      "missed the fit's rollout or grid checks, so the paper's energy was kept; a larger n_init "
                      "gives the flow more tries, or verify shows whether these points trap a start")
        warnings.warn("the learned model fails the quick verify checks: "
                      + "; ".join(f"{c.name}: {c.message}" for c in failed)
                      + f". Remedy: {remedy}; periodic_ds.verify.verify(model) gives the full report.",
                      RuntimeWarning, stacklevel=3)
    if terms.get("phase_law") is False:
        warnings.warn(f"the timing law could not be learned ({terms.get('phase_reason')}); the system moves "
                      "along the loop at the demonstrated speed (tangential='speed') instead. Remedy: a "
                      "recording of at least one whole lap that goes round one way, or tangential='speed' to "
                      "ask for this law", RuntimeWarning, stacklevel=3)
    if "passed" in terms and not terms["passed"] and not terms.get("within_core", False):
        warnings.warn(
            f"none of {n_trainings} trainings of V passed the rollout check (settled loop mean "
            f"{100 * terms['check_mean']:.1f}% / worst {100 * terms['check_worst']:.1f}% of the diagonal, "
            f"coverage {100 * terms['check_coverage']:.1f}%, min speed {terms['check_min_speed']:.2f}); "
            "kept the closest. Remedy: a larger n_init or more epochs; for the paper's energy, "
            "energy_type='flow'.", RuntimeWarning, stacklevel=3)


def _check_params(self):
    """Every hyperparameter of a :class:`PeriodicDS` checked, each with its own message."""
    if self.dtype not in _DTYPES:
        raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")
    if self.tangential not in TANGENTIAL_MODES:
        raise ValueError(f"tangential must be one of {TANGENTIAL_MODES}, got {self.tangential!r}")
    for name in ("level", "convergence", "gamma", "eta", "speed_factor", "track_gain"):
        if not float(getattr(self, name)) > 0:
            raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
    if self.rate is not None and not float(self.rate) > 0:
        raise ValueError(f"rate must be positive or None (max(convergence × 2π / the period, min_rate)), got "
                         f"{self.rate!r}")
    if self.lr is not None and not float(self.lr) > 0:
        raise ValueError(f"lr must be positive or None (the energy's default), got {self.lr!r}")
    for name in ("mu1", "mu2", "mu3", "band", "track_band", "tangent_band", "min_rate"):
        if not float(getattr(self, name)) >= 0:
            raise ValueError(f"{name} must be non-negative, got {getattr(self, name)!r}")
    if self.energy_type not in ("auto", "neum", "flow"):
        raise ValueError(f"energy_type must be 'auto', 'neum' or 'flow', got {self.energy_type!r}")
    if min(self._schedule("flow")[0], self._schedule("neum")[0], int(self.flow_layers), int(self.flow_knots)) < 1:
        raise ValueError("epochs, flow_layers and flow_knots must be positive integers")
    if self.flow_tol is not None and not float(self.flow_tol) > 0:
        raise ValueError(f"flow_tol must be positive or None (the whole epochs budget), got {self.flow_tol!r}")
    for name in ("flow_smoothing", "flow_shape"):
        if not float(getattr(self, name)) >= 0:
            raise ValueError(f"{name} must be non-negative, got {getattr(self, name)!r}")
    if isinstance(self.n_jobs, bool) or not isinstance(self.n_jobs, (int, np.integer)) or not (
            self.n_jobs >= 1 or self.n_jobs == -1):
        raise ValueError(f"n_jobs must be a positive integer or -1 (one per core), got {self.n_jobs!r}")
    if int(self.n_init) < 1 or int(self.width) < 1 or int(self.track_max_points) < 2:
        raise ValueError("epochs, n_init and width must be positive integers, track_max_points at least 2")
    if not (isinstance(self.laps, str) and self.laps in ("auto", "all", "medoid")):
        raise ValueError(f"laps must be 'auto', 'all' or 'medoid', got {self.laps!r}")
    if not (isinstance(self.plane, str) and self.plane == "pca"):
        pair = np.asarray(self.plane)
        if isinstance(self.plane, str) or pair.shape != (2,) or pair.dtype.kind not in "iu" or pair[0] == pair[1]:
            raise ValueError(f"plane must be 'pca' or two distinct coordinate indices, got {self.plane!r}")


def _orientations(demos, keep) -> list | None:
    """The kept samples' orientations ``(n, 4)`` per kept slice, or None; all demonstrations or none have them."""
    given = [d.orientations is not None for d in demos]
    if not any(given):
        return None
    if not all(given):
        raise DemonstrationError(f"{given.count(False)} of {len(demos)} demonstrations have no "
                                 "orientations: a pose skill needs Demonstration(..., orientations=...) for "
                                 "every one, or none")
    return [np.asarray(demos[j].orientations, float)[s] for j, s in keep]


def _candidate(self, data, flow, c0, base, k, kind, recordings, verbose):
    """One training of ``V`` of energy ``kind`` (eqs. 4–7, or the flow's curve loss), its system, its checks."""
    desc = f"learning V ({k + 1}/{self.n_init}, {'flow' if kind == 'flow' else 'paper'} energy)"
    t0 = time.perf_counter()
    epochs, lr = self._schedule(kind)
    if kind == "flow":
        energy = FlowEnergy(knots=self.flow_knots, n_layers=self.flow_layers, center=c0).double()
        if k > 0:  # the flow starts as the identity; a restart turns its couplings' axes at random (its seed)
            with torch.no_grad():
                energy.angles.uniform_(0.0, np.pi)
        energy.center.requires_grad_(bool(self.learn_center))
        terms = train_flow(energy, data.x, flow["phases"], epochs=epochs, lr=lr, level=self.level,
                           smoothing=float(self.flow_smoothing), shape=flow["shape"],
                           shape_weight=float(self.flow_shape), progress=verbose,
                           desc=desc, stopping={"rtol": None if self.flow_tol is None else float(self.flow_tol)})
    else:
        energy = NeumEnergy(2, width=self.width, eta=self.eta, center=c0).to(_DTYPES[self.dtype])
        energy.center.requires_grad_(bool(self.learn_center))
        terms = train_energy(energy, data, epochs=epochs, lr=lr, progress=verbose, desc=desc,
                             level=self.level, gamma=self.gamma, mu1=self.mu1, mu2=self.mu2, mu3=self.mu3,
                             use_trend=self.use_trend)
    train_s = time.perf_counter() - t0
    terms.update(steps.validation_score(energy, data, self.level), energy_kind=kind)
    energy = energy.double()
    orientation = steps.travel_orientation(energy, data)
    plan = (["timing law"] if self.tangential in ("phase", "speed") else []) + (
        ["rollout check", "grid checks"] if self.n_init > 1 else [])
    report, check_s = None, None
    with Stages(f"checking V ({k + 1}/{self.n_init})", plan, enabled=verbose) as stages:
        if self.tangential == "phase":  # the speed law first: its settled loop carries the phase
            stages.start("timing law")
            system = PeriodicSystem(energy_model=energy, orientation=orientation,
                                    **dict(base, tangential="speed"))
            law, record = steps.learn_phase(system, demonstrations=recordings)
            terms.update(record)
            system = system if law is None else law
        else:
            system = PeriodicSystem(energy_model=energy, orientation=orientation, **base)
        if self.tangential == "speed":  # per candidate, so that the rollout check sees the final system
            stages.start("timing law")
            system = system.replace(speed_gain=steps.calibrate_rhythm(system))
        if self.n_init > 1:
            t0 = time.perf_counter()
            stages.start("rollout check")
            terms.update(steps.rollout_check(system))
            stages.start("grid checks")
            report = quick_check(system)
            terms["quick_check_passed"] = bool(report.passed)
            check_s = time.perf_counter() - t0
    return system, terms, report, (train_s, check_s)

"""``PeriodicDS``: the stable periodic dynamical system, end to end."""

from __future__ import annotations

import time
import warnings

import numpy as np
import torch
from sklearn.base import BaseEstimator
from torch import nn

from .datasets import DemonstrationError, as_demonstrations, estimate_period, medoid_lap, split_laps
from .datasets._checks import check_loop
from .dynamics import GPVelocityField, project_velocity, tangent_directions, tangential_floor
from .energy import EnergyTrainingSet, NeumEnergy, train_energy
from .geometry import angular_backtracking, area_centroid, winding_number

__all__ = ["PeriodicDS", "NotFittedError"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32}
#: limits of the rollout check (fractions of the diagonal; speed: of the demonstrated median)
_CHECK_LIMITS = {"mean": 0.015, "worst": 0.05, "coverage": 0.05, "min_speed": 0.3}
#: a passing candidate within this fraction of every distance limit ends the restarts
_GOOD_ENOUGH = 1 / 3


class NotFittedError(ValueError, AttributeError):
    """Raised when a model is used before :meth:`PeriodicDS.fit`."""


class PeriodicDS(BaseEstimator, nn.Module):
    """Autonomous dynamical system that converges onto a demonstrated loop.

    ``ẋ = o(x) + u(x)`` with ``o`` a GP fit of the demonstrated velocities and
    ``u`` the minimum-norm correction that makes ``V̇ = −(d/c)(V − c)``
    (paper eqs. 10-15), so ``V → c`` exponentially and the state settles on the
    level set ``V = c`` learned through the demonstration (eqs. 1-7).

    Demonstrations in more than two dimensions (paper section III.D, eq. 16)
    are split into a *periodic pair* of coordinates ``p`` (the plane chosen by
    ``plane``), which carries the system above, and *tracked* coordinates
    ``z``, each regressed on ``p`` by a GP ``z ≈ f(p)`` and driven by
    ``ż = −k (z − f(p)) + ∇f(p) · ṗ``, so the tracking error ``e = z − f(p)``
    obeys ``ė = −k e``.  The paper takes ``p = (x₁, x₂)`` and one tracked
    ``x₃``; here the plane defaults to the two principal axes of the
    demonstration (the robot's "U" is drawn on a plane tilted by about 27°
    from x–y, where the paper's choice leaves 2.4× more spread for the
    tracker), and any number of further coordinates are tracked the same way.
    The speed bound applies to the whole velocity: where ``‖(ṗ, ż)‖`` would
    exceed it, both parts are scaled by the same factor ``s < 1``, so ``V``
    still moves towards ``c`` and ``ė = −s k e`` still decays; eq. 15 and
    ``ė = −k e`` hold exactly wherever the bound is not active.

    Parameters
    ----------
    level : float, default=1.0
        The level ``c`` of the loop.
    rate : float, default=3.0
        The constant ``d`` of eq. 11 (``d/c`` is the convergence rate, 1/s).
    gamma : float, default=1.5
        ``γ`` of eq. 5.
    mu1, mu2 : float, default=0.3, 0.001
        Weights of ``J_c + J_t`` and of the weight penalty (eq. 7).
    mu3 : float, default=1.0
        Weight of our shape term ``J_s`` (see
        :func:`periodic_ds.energy.energy_loss`); ``0`` is the paper's loss.
    epochs : int, default=2000
    lr : float, default=0.01
        Adam's learning rate.
    width : int, default=10
        Hidden width of the four networks.
    eta : float, default=0.1
        ``η`` of eq. 1, in normalised units.
    use_trend : bool, default=True
        Include ``J_t`` (``False`` for the paper's ablation).
    learn_center : bool, default=True
        Learn ``x_c`` (``False`` keeps the initial centre).
    center_init : {"inner", "centroid", "mean"} or array-like of shape (2,)
        Initial centre: the interior point farthest from the demonstration
        ("inner", default: the most star-shaped view of a non-convex loop),
        the centroid of the enclosed area, the mean of the samples, or a point
        in user units.
    tangential : {"speed", "floor", "none"}, default="speed"
        What moves the state along the level set.  "speed" sets the
        velocity's component along the level set to the demonstrated speed
        (a GP regression of the speed, whose prior mean is the mean speed, so
        it does not fade away from the data), scaled by ``speed_gain_`` so
        that the settled loop has the demonstrated period; "floor" only
        raises it to at least that speed (see
        :func:`periodic_ds.dynamics.tangential_floor`); "none" is the
        paper's system, which can stall on the loop.  The normal component,
        hence eq. 15, is the same in all three.
    speed_factor : float, default=2.0
        Speed bound ``v̄`` = ``speed_factor`` × the largest demonstrated speed
        (of the whole state, in every dimension).
    gp_max_points : int, default=400
        Subsample size for the GP of ``o(x)``.
    n_init : int, default=5
        Most independent trainings of ``V`` (restarts from new random
        weights).  With ``n_init > 1`` each candidate is validated by rollouts
        (:meth:`_rollout_check`: settled loops on the demonstration, covering
        it, without stall) and by the grid checks of
        :func:`periodic_ds.verify.quick_check` (no spurious critical point
        near the loop, ...).  Among the candidates that pass the rollouts,
        those that also pass the grid checks come first, and of them the one
        whose settled loops lie closest to the demonstration is kept
        (``quality``: the larger of their mean and worst distances, relative
        to the limits); the restarts stop early at a candidate that passes
        both within a third of both limits.  If none passes the rollouts, the
        one with the smallest excess is kept.
        On the robot's "T" (before ``track_band``), the first candidate
        to pass (worst 3.5 % of the diagonal) drew 9.4 mm from the
        demonstration at worst, the best of five (1.2 %) 3.2 mm.  With
        ``n_init = 1`` no rollouts are made and ``training_`` reports a
        geometric score only.
    band : float, default=0.05
        Offset of the points just inside/outside the loop used by ``J_s``, in
        normalised units (the demonstration's RMS radius is 1).
    plane : "pca" or pair of int, default="pca"
        The periodic pair of coordinates of a demonstration with more than two
        dimensions: "pca" takes the plane of largest spread (the first two
        principal axes, right-handed, oriented so that the first axis' largest
        component is positive); a pair of indices takes those coordinates as
        they are (``(0, 1)`` is the paper's x–y).  Planar demonstrations are
        never rotated.
    track_gain : float, default=5.0
        ``k`` of eq. 16 (1/s): the tracked coordinates converge onto
        ``f(p)`` as ``e^{−k t}``.  The paper gives no value.
    track_max_points : int, default=1500
        Subsample size for the GP ``f`` of the tracked coordinates.  Larger
        than ``gp_max_points``: the height of a drawing varies on a finer
        scale along the loop than its velocity, and an even subsample of 400
        of the robot's "T" doubles the mean distance of the lifted
        demonstration to itself (2.5 mm against 1.3 mm with all 1087 points).
        The band copies (``track_band``) count.
    track_band : float, default=0.03
        ``f`` is also fitted to the demonstrated heights copied to ``±
        track_band`` along the planar normal of the path (normalised units: the
        RMS radius is 1; ``0`` fits the samples only).  Without the copies a GP
        on one lap overshot 3 mm outside a corner of the robot's "T" by 12 mm;
        with them its worst distance to the demonstration on the simulated Panda
        is 3.6 mm (see :func:`_band_samples`).
    laps : {"auto", "all", "medoid"}, default="auto"
        Which demonstrated laps the model learns from.  "all" learns the
        energy, ``o`` and ``f`` from every sample (the paper's choice).
        "medoid" cuts each demonstration into whole laps
        (:func:`~periodic_ds.datasets.split_laps`, period measured on the
        periodic pair, cuts where the laps lie closest together in all
        coordinates, so the lap ends close to its start in height too) and
        learns from the one lap closest to all the others
        (:func:`~periodic_ds.datasets.medoid_lap`, distances in all
        coordinates); with fewer than two laps to choose from it learns from
        all samples.  "auto" is "medoid" for demonstrations with tracked
        coordinates and "all" for planar ones.

        Why: eq. 16 needs each tracked coordinate to be a *function* of the
        periodic pair.  Laps that pass over nearly the same planar path at
        different heights (up to 35 mm apart on the robot's "U" and "T")
        break that: the GP ``f`` then interpolates between the laps, so the
        reference height along the settled loop switches from one lap's to
        another's, and the planar level set settles between laps.  One lap
        gives a single-valued ``f`` and a loop that is a demonstrated motion:
        on the simulated Panda the mean / worst distance to the demonstration
        (every lap) goes from 6.5 / 33 mm ("all") to 1.1 / 3.8 mm on "U" and
        from 3.8 / 10 mm to 0.4 / 2.1 mm on "T" (``benchmarks/reports/sim``).
        Planar laps have no such ambiguity and averaging them smooths the
        drawing, so "auto" keeps them all.
    auto : bool, default=False
        Tune ``gamma``, ``mu1``, ``rate``, ``width`` and ``center_init`` first
        (Optuna, ``auto_trials`` trials scored on a held-out part of the
        demonstration; see :mod:`periodic_ds.tuning`).  ``fit`` *sets* the
        chosen values on this estimator (and ``level = 1``), so ``get_params``
        and saved files show what was used; ``tuning_`` summarises the search.
        Needs Optuna (the ``tune`` extra).
    auto_trials : int, default=20
    dtype : {"float32", "float64"}, default="float32"
        Precision of the *training* of ``V`` (float32 is about twice as fast
        on a CPU).  The fitted model always evaluates in float64.
    random_state : int or None
    verbose : bool
        Progress bar while learning ``V``.

    Attributes
    ----------
    center_ : ndarray (n_features_in_,)
        Learned centre ``x_c`` in user units (for more than two dimensions, the
        planar centre lifted onto the tracked surface ``z = f(p)``).
    level_ : float
        ``c``.
    max_speed_ : float
        Speed bound in user units per second.
    energy_ : NeumEnergy
        The learned energy, in normalised coordinates.
    gp_ : GPVelocityField
        ``o(x)`` (first two outputs) and the demonstrated speed (third), in
        normalised coordinates.
    offset_, scale_ : ndarray (2,), float
        Normalisation of the periodic pair, ``p_n = (p − offset_) / scale_``.
    n_features_in_ : int
        Dimension ``D`` of the state.
    frame_origin_, frame_basis_ : ndarray (D,), ndarray (D, D)
        Frame of the coordinates ``y = (x − frame_origin_) @ frame_basis_``:
        ``y[..., :2]`` is the periodic pair ``p``, ``y[..., 2:]`` the tracked
        ``z`` (orthonormal columns; the identity for planar data).
    tracker_ : GPVelocityField or None
        ``f``: the tracked coordinates (user units) as a function of ``p_n``
        (eq. 16); ``None`` for planar data.
    orientation_ : float
        Direction of travel relative to ``∇V`` turned by +90°.
    speed_gain_ : float
        Scale of the demonstrated speed along the loop (``tangential="speed"``),
        calibrated so that the settled period is the demonstrated one.
    training_ : dict
        Final loss terms of the kept training and the validation scores.
    fit_times_ : dict
        Wall-clock seconds: ``original_system_s`` (GP fit), ``energy_s`` and
        ``validation_s`` (one entry per training of ``V``).
    demonstrations_ : list of ndarray (n_k, D)
        The demonstrated positions the model learned from (user units), for
        plots and checks: the chosen lap when ``laps`` selects one.
    laps_ : dict
        What ``laps`` did: ``mode`` ("all" or "medoid"), ``n_laps`` (whole laps
        found) and, for "medoid", the chosen lap (``demonstration``,
        ``start``, ``stop``: sample indices into the given demonstration) and
        each candidate's ``cost`` (mean distance to the other laps, user
        units).
    """

    def __init__(self, level=1.0, rate=3.0, gamma=1.5, mu1=0.3, mu2=1e-3, mu3=1.0, epochs=2000, lr=0.01,
                 width=10, eta=0.1, use_trend=True, learn_center=True, center_init="inner",
                 tangential="speed", speed_factor=2.0, gp_max_points=400, n_init=5, band=0.05,
                 plane="pca", track_gain=5.0, track_max_points=1500, track_band=0.03, laps="auto", auto=False,
                 auto_trials=20, dtype="float32", random_state=None, verbose=False):
        nn.Module.__init__(self)
        self.level = level
        self.rate = rate
        self.gamma = gamma
        self.mu1 = mu1
        self.mu2 = mu2
        self.mu3 = mu3
        self.epochs = epochs
        self.lr = lr
        self.width = width
        self.eta = eta
        self.use_trend = use_trend
        self.learn_center = learn_center
        self.center_init = center_init
        self.tangential = tangential
        self.speed_factor = speed_factor
        self.gp_max_points = gp_max_points
        self.n_init = n_init
        self.band = band
        self.plane = plane
        self.track_gain = track_gain
        self.track_max_points = track_max_points
        self.track_band = track_band
        self.laps = laps
        self.auto = auto
        self.auto_trials = auto_trials
        self.dtype = dtype
        self.random_state = random_state
        self.verbose = verbose

    # sklearn's repr and nn.Module's clash; keep sklearn's.
    __repr__ = BaseEstimator.__repr__

    # ------------------------------------------------------------------ fit
    def fit(self, demonstrations, y=None):
        """Learn ``V`` and ``o`` from one or several demonstrations.

        Parameters
        ----------
        demonstrations : Demonstration, list of Demonstration, or ndarray (n, D)
            Demonstrations of one skill, ``D ≥ 2`` (an array is taken as
            positions sampled at ``dt = 0.02``).
        y : ignored

        Returns
        -------
        self
        """
        self._check_params()
        demos = as_demonstrations(demonstrations, type(self).__name__)
        dim = demos[0].dim
        if dim < 2:
            raise DemonstrationError(f"{type(self).__name__} needs demonstrations of at least 2 dimensions, "
                                     f"got {dim}-D")
        pos = [np.asarray(d.positions, float) for d in demos]
        vel = [np.asarray(d.velocities, float) for d in demos]
        origin, basis = _frame(np.concatenate(pos), self.plane)
        ys = [(p - origin) @ basis for p in pos]
        for d, y in zip(demos, ys):  # a figure eight, a line or an open stroke has no loop to learn
            check_loop(y[:, :2], name=d.name)
        if self.auto:  # on all the data: each trial applies ``laps`` to its own training part
            self._auto_tune(demos)
        keep, self.laps_ = self._select_laps(demos, ys)
        pos, vel, ys = ([a[j][s] for j, s in keep] for a in (pos, vel, ys))
        dtype = _DTYPES[self.dtype]
        rng = np.random.default_rng(self.random_state)

        self.n_features_in_ = dim
        self.frame_origin_, self.frame_basis_ = origin, basis
        yvel = [v @ basis for v in vel]
        plane = np.concatenate([y[:, :2] for y in ys])
        self.offset_ = plane.mean(0)
        self.scale_ = float(np.sqrt(((plane - self.offset_) ** 2).sum(-1).mean()))
        npos = [(y[:, :2] - self.offset_) / self.scale_ for y in ys]
        nvel = [v[:, :2] / self.scale_ for v in yvel]

        speed = np.linalg.norm(np.concatenate(nvel), axis=-1)
        targets = np.column_stack([np.concatenate(nvel), speed])
        t0 = time.perf_counter()
        self.gp_ = GPVelocityField(max_points=self.gp_max_points, random_state=self.random_state).fit(
            np.concatenate(npos), targets, center_y=[False, False, True])
        self.tracker_ = None
        if dim > 2:  # eq. 16: the tracked coordinates as a function of the periodic pair
            tp, tz = _band_samples(npos, [y[:, 2:] for y in ys], float(self.track_band))
            self.tracker_ = GPVelocityField(max_points=self.track_max_points, random_state=self.random_state).fit(
                tp, tz, center_y=[True] * (dim - 2))
        timings = {"original_system_s": time.perf_counter() - t0, "energy_s": [], "validation_s": []}
        self.speed_gain_ = 1.0
        self.max_speed_ = float(self.speed_factor * np.linalg.norm(np.concatenate(vel), axis=-1).max())
        self.level_ = float(self.level)
        self.demonstrations_ = pos
        self.dt_ = float(np.median([demos[j].dt for j, _ in keep]))

        c0 = self._initial_center(npos)
        data = EnergyTrainingSet.build(npos, nvel, center=c0, band=self.band, dtype=dtype)
        loss_kw = dict(level=self.level, gamma=self.gamma, mu1=self.mu1, mu2=self.mu2, mu3=self.mu3,
                       use_trend=self.use_trend)
        best = None
        scores = []
        for k in range(self.n_init):
            torch.manual_seed(int(rng.integers(2**31)))
            energy = NeumEnergy(2, width=self.width, eta=self.eta, center=c0).to(dtype)
            energy.center.requires_grad_(bool(self.learn_center))
            t0 = time.perf_counter()
            terms = train_energy(energy, data, epochs=self.epochs, lr=self.lr, progress=self.verbose,
                                 desc=f"learning V ({k + 1}/{self.n_init})", **loss_kw)
            timings["energy_s"].append(time.perf_counter() - t0)
            terms.update(_validation_score(energy, data, self.level))
            self._set_energy(energy, data)
            # the rhythm is calibrated per candidate, so the rollout check sees the final system
            self.speed_gain_ = 1.0
            if self.tangential == "speed":
                self.speed_gain_ = self._calibrate_rhythm()
            grid_report = None
            if self.n_init > 1:
                from .verify import quick_check

                t0 = time.perf_counter()
                terms.update(self._rollout_check())
                grid_report = quick_check(self)
                terms["quick_check_passed"] = bool(grid_report.passed)
                timings["validation_s"].append(time.perf_counter() - t0)
            scores.append(float(terms["score"]))
            # rollouts first, then the grid checks (spurious critical points the starts missed), then closeness
            key = (float(terms["score"]), not terms.get("quick_check_passed", True), float(terms.get("quality", 0.0)))
            if best is None or key < best[3]:
                best = (self.energy_, terms, self.speed_gain_, key, grid_report)
            if key[0] == 0 and not key[1] and key[2] <= _GOOD_ENOUGH:
                break
        energy, terms, self.speed_gain_, _, grid_report = best
        self._set_energy(energy, data)
        self.training_ = {k: v for k, v in terms.items() if k != "history"}
        self.training_["attempts"] = len(scores)
        self.training_["attempt_scores"] = scores
        self.fit_times_ = timings
        self.loss_history_ = terms["history"]
        self._warn_if_unsafe(grid_report)
        if self.n_init > 1 and not terms.get("passed", False):
            warnings.warn(
                f"none of {len(scores)} trainings of V passed the rollout check (settled loop mean "
                f"{100 * terms['check_mean']:.1f}% / worst {100 * terms['check_worst']:.1f}% of the diagonal, "
                f"coverage {100 * terms['check_coverage']:.1f}%, min speed {terms['check_min_speed']:.2f}); "
                "kept the closest. More epochs or n_init may help.", RuntimeWarning, stacklevel=2)
        return self

    def _select_laps(self, demos, ys):
        """Apply ``laps``: the samples to learn from, as ``(demonstration index, slice)`` pairs, and what was done
        (``laps_``).

        Candidates are the whole laps of every demonstration (its period
        measured on the periodic pair ``ys[k][:, :2]``, cut at the sample
        where its laps agree best in all coordinates); a demonstration in
        which no period is found is one candidate as a whole.
        """
        mode = self.laps if self.laps != "auto" else ("medoid" if demos[0].dim > 2 else "all")
        cands = []
        for j, (d, y) in enumerate(zip(demos, ys)):
            period = estimate_period(y[:, :2])
            sl = split_laps(y, period=period, anchor="consistent") if period is not None else []
            cands += [(j, s) for s in sl] if sl else [(j, slice(0, len(y)))]
        info = {"mode": "all", "n_laps": len(cands)}
        if mode == "all" or len(cands) < 2:
            return [(j, slice(None)) for j in range(len(demos))], info
        k, cost = medoid_lap([ys[j][s] for j, s in cands])
        j, s = cands[k]
        info.update(mode="medoid", demonstration=int(j), start=int(s.start), stop=int(s.stop),
                    cost=[float(c) for c in cost])
        return [(j, s)], info

    def _warn_if_unsafe(self, rep=None):
        """Warn when :func:`periodic_ds.verify.quick_check` (grid checks, no rollouts) fails; ``rep``: its report
        on this very model, if the restarts already made it."""
        from .verify import quick_check

        rep = quick_check(self) if rep is None else rep
        self.training_["quick_check"] = rep.summary()
        if not rep.passed:
            warnings.warn("the learned model fails the quick verify checks: "
                          + "; ".join(f"{c.name}: {c.message}" for c in rep.checks if not c.passed)
                          + " (periodic_ds.verify.verify(model) gives the full report)", RuntimeWarning,
                          stacklevel=3)

    def _auto_tune(self, demos):
        """``auto=True``: tune γ, μ1, d, the width and the initial centre, then *set* them.

        The search (:func:`periodic_ds.tuning.tune`, Optuna, in memory) fits
        on all but a held-out part of the demonstration and scores the
        held-out part; the chosen values replace this estimator's
        hyperparameters (``level`` is fixed to 1, so ``rate`` is ``d/c``) and
        the search is summarised in ``tuning_``.
        """
        from .tuning import SEARCH_SPACE, tune

        skip = set(SEARCH_SPACE) | {"auto", "auto_trials", "epochs", "verbose", "level"}
        fixed = {k: v for k, v in self.get_params().items() if k not in skip}
        res = tune(demos, n_trials=int(self.auto_trials), storage="memory", random_state=self.random_state,
                   epochs=max(100, int(self.epochs) // 2), base_params={**fixed, "n_init": 1})
        self.set_params(level=1.0, **{k: res.best_params[k] for k in SEARCH_SPACE})
        self.tuning_ = {k: v for k, v in res.to_dict().items() if k != "trials"}

    def _set_energy(self, energy, data):
        """Install a trained energy (as float64) and the quantities derived from it."""
        energy = energy.double()
        energy.requires_grad_(False)
        energy.eval()
        self.energy_ = energy
        _, g = energy.energy_and_gradient(data.x.double())
        t = tangent_directions(g, 1.0)
        self.orientation_ = 1.0 if float((t * data.xdot.double()).sum()) >= 0 else -1.0
        self.center_ = self.from_plane(energy.center.detach().cpu().numpy().astype(float) * self.scale_
                                       + self.offset_)

    def _rollout_check(self, t_max=None, dt=None):
        """Validation of a candidate energy by rollouts (used to choose among restarts).

        Rolls out from the demonstration's first point, 8 points on the border
        of a box 1.5x the demonstration's extent and a 4x4 grid inside it (the
        starts of ``benchmarks/core_check.py``; with a 3x3 grid a trap at one
        corner of star2's box went unseen), for
        ``max(10 s, 3.5 periods)``, and
        checks the last 1.5 periods against the demonstration (for more than two
        dimensions, their projections onto the periodic plane: the energy decides
        only those, and a tracked coordinate that varies from loop to loop
        would hide the choice): mean distance below
        1.5% and worst below 5% of the bounding-box diagonal, the
        demonstration covered within 5%, no stall (windowed speed above 30% of
        the demonstrated median).  ``score`` adds the relative excesses;
        ``quality`` is the larger of the mean and worst distances of the
        settled loops, each relative to its limit (``≤ 1`` when they pass).
        Coverage is left out of it: it measures the demonstration's farthest
        sample, a lap drawn wide, more than the drawn loop.
        """
        from .evaluation import reproduce

        period, _ = self._demo_period()
        t_max = max(10.0, 3.5 * period) if t_max is None else t_max
        dt = min(0.02, period / 100) if dt is None else dt  # a coarser step stepped over a trap of star2
        summary, *_ = reproduce(self, t_max=t_max, dt=dt, n_starts=8, n_grid=4,
                                settle_fraction=min(0.5, 1.5 * period / t_max), in_plane=True)
        w = summary["worst_over_starts"]
        mean, worst, cover, speed = w["mean"], w["worst"], w["coverage_worst"], w["min_speed"]
        lim = _CHECK_LIMITS
        rel = (mean / lim["mean"], worst / lim["worst"], cover / lim["coverage"])
        excess = sum(max(0.0, r - 1) for r in rel) + max(0.0, 1 - speed / lim["min_speed"])
        return {"check_mean": mean, "check_worst": worst, "check_coverage": cover, "check_min_speed": speed,
                "passed": bool(excess == 0), "score": float(excess), "quality": float(max(rel[:2]))}

    def _demo_period(self):
        """Period (s) of the first demonstration, and whether it was measured.

        :func:`~periodic_ds.datasets.estimate_period` when it finds a repeat;
        otherwise the duration of one turn estimated from the path length at
        the median speed (``measured = False``).
        """
        first = self.demonstrations_[0]
        laps = getattr(self, "laps_", None) or {}
        if laps.get("mode") == "medoid":  # one whole lap: too short for estimate_period
            return (laps["stop"] - laps["start"]) * self.dt_, True
        n = estimate_period(first)
        if n is not None:
            return n * self.dt_, True
        seg = np.linalg.norm(np.diff(first, axis=0), axis=-1)
        return seg.sum() / max(np.median(seg) / self.dt_, 1e-12) / max(_turns(self.to_plane(first)), 1.0), False

    def _calibrate_rhythm(self, max_gain=2.0):
        """Speed gain that gives the settled loop the demonstrated period.

        The settled loop is the level set ``V = c``, not the demonstrated
        polyline, and the speed regression is evaluated on it, so its period
        differs slightly from the demonstration's (a few percent).  One
        rollout from the demonstration's first point measures it (both
        periods by :func:`~periodic_ds.datasets.estimate_period`); the
        tangential speed is then scaled by ``T_rep / T_demo`` (clipped to
        ``[1/max_gain, max_gain]``).  This changes only the motion along the
        level set, never the convergence of ``V``.
        """
        from .metrics import estimate_loop_period

        period, measured = self._demo_period()
        if not measured:
            return 1.0
        dt = min(0.05, period / 100)
        path = self.rollout(self.demonstrations_[0][0], t_max=max(10.0, 4.0 * period), dt=dt)
        rep = estimate_loop_period(path[len(path) // 3:], dt)
        if not np.isfinite(rep) or rep <= 0:
            return 1.0
        return float(np.clip(rep / period, 1 / max_gain, max_gain))

    def _check_params(self):
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")
        if self.tangential not in ("floor", "speed", "none"):
            raise ValueError(f"tangential must be 'floor', 'speed' or 'none', got {self.tangential!r}")
        for name in ("level", "rate", "gamma", "lr", "eta", "speed_factor"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("mu1", "mu2", "mu3", "band"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if int(self.epochs) < 1 or int(self.n_init) < 1 or int(self.width) < 1 or int(self.track_max_points) < 2:
            raise ValueError("epochs, n_init and width must be positive integers, track_max_points at least 2")
        if not float(self.track_band) >= 0:
            raise ValueError(f"track_band must be non-negative, got {self.track_band!r}")
        if not float(self.track_gain) > 0:
            raise ValueError(f"track_gain must be positive, got {self.track_gain!r}")
        if not (isinstance(self.laps, str) and self.laps in ("auto", "all", "medoid")):
            raise ValueError(f"laps must be 'auto', 'all' or 'medoid', got {self.laps!r}")
        if not (isinstance(self.plane, str) and self.plane == "pca"):
            pair = np.asarray(self.plane)
            if isinstance(self.plane, str) or pair.shape != (2,) or pair.dtype.kind not in "iu" or pair[0] == pair[1]:
                raise ValueError(f"plane must be 'pca' or two distinct coordinate indices, got {self.plane!r}")

    def _initial_center(self, npos):
        ci = self.center_init
        if isinstance(ci, str):
            if ci == "mean":
                return np.zeros(2)
            if ci == "centroid":
                return area_centroid(npos[0])
            if ci == "inner":
                return _inner_point(npos)
            raise ValueError(f"center_init must be 'inner', 'centroid', 'mean' or a point, got {ci!r}")
        c = np.asarray(ci, float).reshape(-1)
        d = self.n_features_in_
        if c.shape != (d,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center_init must be a finite point of shape ({d},), got {ci!r}")
        return (self.to_plane(c) - self.offset_) / self.scale_

    # --------------------------------------------------------- evaluation
    def _require_fitted(self):
        if not hasattr(self, "energy_"):
            raise NotFittedError("this PeriodicDS is not fitted yet: call fit(demonstrations) first")

    def _check_x(self, x, name="x") -> np.ndarray:
        self._require_fitted()
        arr = np.asarray(x, dtype=float)
        d = self.n_features_in_
        if arr.ndim < 1 or arr.shape[-1] != d:
            raise ValueError(f"{name} must have shape (..., {d}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or infinite values")
        return arr

    def _frame_coords(self, x: np.ndarray) -> np.ndarray:
        """``y = (x − frame_origin_) @ frame_basis_`` (the identity for planar models)."""
        if self.n_features_in_ == 2:  # planar data is never rotated
            return x
        with np.errstate(over="ignore", invalid="ignore"):
            return (x - self.frame_origin_) @ self.frame_basis_

    def _to_tensor(self, x, name="x"):
        """Normalised periodic pair ``p_n`` of ``x (..., D)`` as a float64 tensor ``(..., 2)``."""
        y = self._frame_coords(self._check_x(x, name))
        return torch.as_tensor((y[..., :2] - self.offset_) / self.scale_, dtype=torch.float64)

    def to_plane(self, x) -> np.ndarray:
        """The periodic pair ``p`` of states ``x``, ``(..., D) -> (..., 2)`` (user units, frame axes)."""
        y = self._frame_coords(self._check_x(x))
        return np.array(y[..., :2], dtype=float)

    def from_plane(self, p, offset=0.0) -> np.ndarray:
        """States on the tracked surface above plane points, ``(..., 2) -> (..., D)``.

        ``z = f(p) + offset`` (eq. 16's target plus an optional offset, user
        units, broadcast against ``(..., D − 2)``); the identity for planar
        models.
        """
        self._require_fitted()
        p = np.asarray(p, float)
        if p.ndim < 1 or p.shape[-1] != 2:
            raise ValueError(f"p must have shape (..., 2), got {p.shape}")
        if self.n_features_in_ == 2:
            return p.copy()
        z = self.tracker_.predict((p - self.offset_) / self.scale_) + np.asarray(offset, float)
        return self._frame_coords_inverse(np.concatenate([p, z], axis=-1))

    def _frame_coords_inverse(self, y):
        return y @ self.frame_basis_.T + self.frame_origin_

    def energy(self, x) -> np.ndarray:
        """Energy ``V(x)``, ``(..., D) -> (...)`` (dimensionless; a function of ``p`` only)."""
        with torch.no_grad():
            v = self.energy_(self._to_tensor(x)).numpy().astype(float)
        return np.where(np.isnan(v), np.inf, v)  # the input is finite: NaN here is an overflow

    def energy_gradient(self, x) -> np.ndarray:
        """``∇V(x)`` in user units (1/length), ``(..., D) -> (..., D)``."""
        _, g = self.energy_.energy_and_gradient(self._to_tensor(x))
        return self._embed_plane(g.numpy().astype(float) / self.scale_)

    def _embed_plane(self, v2):
        """A planar vector ``(..., 2)`` (frame axes) as a state-space vector ``(..., D)``."""
        return v2 @ self.frame_basis_[:, :2].T

    def nominal_velocity(self, x) -> np.ndarray:
        """The original system ``o(x)`` (GP mean) in user units, ``(..., D) -> (..., D)``.

        For more than two dimensions, the periodic pair's ``o(p)`` with zero
        tracked components (the tracked coordinates have no original system;
        eq. 16 is their whole dynamics).
        """
        xn = self._to_tensor(x).numpy()
        return self._embed_plane(self.gp_.predict(xn)[..., :2] * self.scale_)

    def _field(self, xn: torch.Tensor, create_graph: bool = False):
        """Corrected planar velocity in normalised units and the feasibility mask."""
        v, g = self.energy_.energy_and_gradient(xn, create_graph=create_graph)
        pred = self.gp_.predict_torch(xn)
        o = pred[..., :2]
        vmax = self.max_speed_ / self.scale_
        if self.tangential in ("floor", "speed"):
            tan = tangent_directions(g, self.orientation_)
            speed = torch.clamp(pred[..., 2], min=0.0, max=vmax)
            o = tangential_floor(o, tan, self.speed_gain_ * speed, exact=self.tangential == "speed")
        b = -(self.rate / self.level_) * v + self.rate
        w, feasible = project_velocity(o, g, b, vmax)
        # Far beyond the data V may overflow; head back towards the centre.  The
        # direction is taken from x̄ / max|x̄ᵢ| so that it survives ‖x̄‖² overflowing.
        xbar = torch.clamp(torch.nan_to_num(xn - self.energy_.center), -1e300, 1e300)
        amax = xbar.abs().amax(dim=-1, keepdim=True)
        unit = xbar / torch.where(amax > 0, amax, torch.ones_like(amax))
        un = unit.norm(dim=-1, keepdim=True)
        far = (amax * un > 1e3) | ~torch.isfinite(w).all(-1, keepdim=True)
        home = -vmax * unit / torch.where(un > 0, un, torch.ones_like(un))
        w = torch.where(far, home, w)
        return w, feasible & ~far[..., 0]

    def _full_field(self, y: torch.Tensor, create_graph: bool = False):
        """Velocity in frame coordinates ``(..., D)`` (user units) from ``y (..., D)``: eq. 16 on top of the plane."""
        off = torch.as_tensor(self.offset_, dtype=y.dtype)
        xn = (y[..., :2] - off) / self.scale_
        w, ok = self._field(xn, create_graph=create_graph)
        pdot = w * self.scale_
        if self.tracker_ is None:
            return pdot, ok
        f, jac = self.tracker_.predict_and_jacobian_torch(xn)
        zdot = -self.track_gain * (y[..., 2:] - f) + (jac @ w[..., None])[..., 0]
        zdot = torch.clamp(torch.nan_to_num(zdot), -1e150, 1e150)  # any overflow is scaled away below
        v = torch.cat([pdot, zdot], dim=-1)
        n = v.norm(dim=-1, keepdim=True)
        v = v * torch.clamp(self.max_speed_ / torch.where(n > 0, n, torch.ones_like(n)), max=1.0)
        return v, ok

    def _runtime(self):
        """The :class:`periodic_ds.runtime.RuntimeState` of the fitted model.

        Built on first use and rebuilt whenever a fitted attribute it copies
        changes (``speed_gain_`` after the rhythm calibration, say).
        """
        from .runtime import export_runtime

        d = self.__dict__
        try:  # ids are safe keys: the cache holds the objects, so no id can be reused while it is cached
            key = (id(self._modules["energy_"]), id(d["gp_"]), id(d["tracker_"]), id(d["offset_"]), d["speed_gain_"],
                   d["orientation_"], d["rate"], d["level_"], d["max_speed_"], d["tangential"], d["track_gain"],
                   d["scale_"])
        except KeyError:
            self._require_fitted()
            raise
        cache = d.get("_runtime_cache")
        if cache is None or cache[0] != key:
            state = export_runtime(self.energy_, self.gp_, orientation=self.orientation_, speed_gain=self.speed_gain_,
                                   rate=float(self.rate), level=self.level_, vmax_n=self.max_speed_ / self.scale_,
                                   tangential=self.tangential, track_gp=self.tracker_,
                                   k_track=float(self.track_gain), frame=self, vmax=self.max_speed_)
            d["_runtime_cache"] = cache = (key, state, (self.energy_, self.gp_, self.tracker_, self.offset_))
        return cache[1]

    def _velocity_reference(self, x):
        """The torch path of :meth:`velocity` (autograd for ``∇V``): the reference the fast kernel is tested against."""
        y = self._frame_coords(self._check_x(x))
        v, ok = self._full_field(torch.as_tensor(y, dtype=torch.float64))
        v = v.detach().numpy().astype(float)
        return (v if self.n_features_in_ == 2 else v @ self.frame_basis_.T), ok.numpy()

    def _velocity_fast(self, x):
        from .runtime import field, field_full

        y = self._frame_coords(self._check_x(x))
        if self.n_features_in_ == 2:  # field() has the multi-threaded kernel for large batches
            w, ok = field(self._runtime(), (y - self.offset_) / self.scale_)
            return w * self.scale_, ok
        v, ok = field_full(self._runtime(), y)
        return v @ self.frame_basis_.T, ok

    def velocity(self, x) -> np.ndarray:
        """Corrected velocity ``o(x) + u(x)`` in user units, ``(..., D) -> (..., D)``.

        With more than two dimensions, eq. 16 drives the tracked coordinates.
        Finite and within ``max_speed_`` for every finite ``x``; NaN or
        infinite input raises ``ValueError``.  Evaluated by the compiled
        run-time kernel of :mod:`periodic_ds.runtime` (NumPy where numba is
        absent), which agrees with the torch formulation (:meth:`forward`) to
        floating-point rounding.
        """
        return self._velocity_fast(x)[0]

    def feasible(self, x) -> np.ndarray:
        """Whether the correction problem (eq. 11) is feasible at ``x``, ``(..., D) -> (...)``."""
        return self._velocity_fast(x)[1]

    def forward(self, t, x: torch.Tensor) -> torch.Tensor:
        """Vector field for torch ODE solvers: ``(t, x (..., D)) -> ẋ (..., D)`` in user units.

        Differentiable in ``x`` when ``x.requires_grad``.
        """
        self._require_fitted()
        x64 = x.to(torch.float64)
        basis = torch.as_tensor(self.frame_basis_, dtype=torch.float64)
        y = (x64 - torch.as_tensor(self.frame_origin_, dtype=torch.float64)) @ basis
        v, _ = self._full_field(y, create_graph=x.requires_grad)
        return (v @ basis.T).to(x.dtype)

    def rollout(self, x0, t_max=30.0, dt=0.02, method="rk4") -> np.ndarray:
        """Integrate the system from one or many start points at once.

        Parameters
        ----------
        x0 : array-like of shape (m, D) or (D,)
        t_max : float
            Duration (s).
        dt : float
            Fixed step (s).
        method : {"rk4", "euler"}

        Returns
        -------
        ndarray of shape (m, n_steps + 1, D), or (n_steps + 1, D) for a single
        start of shape (D,); ``n_steps = round(t_max / dt)``.
        """
        x0 = np.asarray(x0, float)
        single = x0.ndim == 1
        xs = np.atleast_2d(x0)
        self._check_x(xs, "x0")
        if not (dt > 0 and t_max > 0 and np.isfinite(dt) and np.isfinite(t_max)):
            raise ValueError(f"t_max and dt must be positive and finite, got t_max={t_max}, dt={dt}")
        if method not in ("rk4", "euler"):
            raise ValueError(f"method must be 'rk4' or 'euler', got {method!r}")
        from .runtime import rollout as rollout_kernel

        n_steps = int(round(t_max / dt))
        traj = rollout_kernel(self._runtime(), self._frame_coords(xs), dt, n_steps, method=method)
        if self.n_features_in_ > 2:
            traj = self._frame_coords_inverse(traj)
        return traj[0] if single else traj


    # ---------------------------------------------------------------- I/O
    def save(self, path):
        """Write the fitted model to ``path`` (safetensors + JSON header, atomic).

        See :mod:`periodic_ds.io` for the format.  Returns the path.
        """
        from . import __version__
        from .io import save_arrays

        self._require_fitted()
        arrays = {f"energy.{k}": v.detach().cpu().numpy() for k, v in self.energy_.state_dict().items()}
        arrays.update({f"gp.{k}": np.asarray(v, float) for k, v in self.gp_.get_state().items()})
        arrays["offset"] = np.asarray(self.offset_, float)
        arrays["frame.origin"] = np.asarray(self.frame_origin_, float)
        arrays["frame.basis"] = np.asarray(self.frame_basis_, float)
        if self.tracker_ is not None:
            arrays.update({f"track.{k}": np.asarray(v, float) for k, v in self.tracker_.get_state().items()})
        arrays.update({f"demo.{i}": np.asarray(p, float) for i, p in enumerate(self.demonstrations_)})
        params = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.get_params().items()}
        header = {
            "library_version": __version__, "class": type(self).__name__, "params": params,
            "fitted": {"scale": self.scale_, "orientation": self.orientation_, "max_speed": self.max_speed_,
                       "speed_gain": self.speed_gain_,
                       "level": self.level_, "dt": self.dt_, "n_demonstrations": len(self.demonstrations_),
                       "n_features": int(self.n_features_in_), "laps": self.laps_},
            "training": self.training_,
        }
        return save_arrays(path, arrays, header)

    @classmethod
    def load(cls, path) -> "PeriodicDS":
        """Read a model written by :meth:`save`.

        Raises
        ------
        periodic_ds.io.ModelFileError
            Missing, truncated, edited or newer-version file.
        """
        import inspect

        from .io import ModelFileError, load_arrays

        arrays, header = load_arrays(path)
        try:
            params = dict(header["params"])
            fitted = header["fitted"]
            known = set(inspect.signature(cls.__init__).parameters) - {"self"}
            unknown = set(params) - known
            if unknown:
                raise ModelFileError(f"{path}: unknown hyperparameters {sorted(unknown)}")
            model = cls(**params)
            model._check_params()
            dtype = torch.float64
            energy = NeumEnergy(2, width=int(model.width), eta=float(model.eta)).to(dtype)
            state = {k[len("energy."):]: torch.as_tensor(v, dtype=dtype)
                     for k, v in arrays.items() if k.startswith("energy.")}
            energy.load_state_dict(state, strict=True)
            energy.requires_grad_(False)
            energy.eval()
            model.energy_ = energy
            model.gp_ = GPVelocityField.from_state(
                {k[len("gp."):]: v for k, v in arrays.items() if k.startswith("gp.")},
                max_points=model.gp_max_points)
            model.offset_ = np.asarray(arrays["offset"], float)
            dim = int(fitted.get("n_features", 2))  # absent in planar files before 3-D support
            model.n_features_in_ = dim
            model.frame_origin_ = np.asarray(arrays.get("frame.origin", np.zeros(dim)), float)
            model.frame_basis_ = np.asarray(arrays.get("frame.basis", np.eye(dim)), float)
            track = {k[len("track."):]: v for k, v in arrays.items() if k.startswith("track.")}
            model.tracker_ = (GPVelocityField.from_state(track, max_points=model.track_max_points)
                              if dim > 2 else None)
            if model.frame_origin_.shape != (dim,) or model.frame_basis_.shape != (dim, dim) or dim < 2:
                raise ValueError(f"frame arrays do not match {dim} dimensions")
            if not np.allclose(model.frame_basis_.T @ model.frame_basis_, np.eye(dim), atol=1e-9):
                raise ValueError("frame basis is not orthonormal")
            if dim > 2 and model.tracker_.alpha_.shape[1] != dim - 2:
                raise ValueError(f"tracker has {model.tracker_.alpha_.shape[1]} outputs for {dim - 2} tracked "
                                 "coordinates")
            model.scale_ = float(fitted["scale"])
            model.orientation_ = float(fitted["orientation"])
            model.speed_gain_ = float(fitted.get("speed_gain", 1.0))  # absent before 0.1.0 final
            model.max_speed_ = float(fitted["max_speed"])
            model.level_ = float(fitted["level"])
            model.dt_ = float(fitted["dt"])
            model.demonstrations_ = [arrays[f"demo.{i}"] for i in range(int(fitted["n_demonstrations"]))]
            model.laps_ = dict(fitted.get("laps") or {"mode": "all", "n_laps": None})  # absent before laps
            if model.laps_.get("mode") not in ("all", "medoid") or (
                    model.laps_["mode"] == "medoid" and not int(model.laps_["stop"]) > int(model.laps_["start"])):
                raise ValueError(f"invalid laps record {model.laps_!r}")
            model.training_ = dict(header.get("training", {}))
            model.center_ = model.from_plane(energy.center.numpy().astype(float) * model.scale_ + model.offset_)
            if any(np.shape(d)[-1:] != (dim,) for d in model.demonstrations_):
                raise ValueError(f"stored demonstrations are not {dim}-D")
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ModelFileError(f"{path}: inconsistent model file ({type(exc).__name__}: {exc})") from exc
        if not (model.scale_ > 0 and model.max_speed_ > 0 and np.all(np.isfinite(model.offset_))):
            raise ModelFileError(f"{path}: invalid normalisation or speed bound")
        return model


def _band_samples(npos, zs, band):
    """Training samples of the tracker ``f``: each demonstrated ``(p, z)`` and, when ``band > 0``, ``z`` again at
    ``p + (−1)^i band·n`` (``n`` the planar unit normal of the path at sample ``i``).

    Samples on a curve leave a GP free across it: fitted to one lap with a
    short length scale, ``f`` overshot by 12 mm 3 mm outside a corner of the
    robot's "T".  The copies ask ``f`` to keep the demonstrated height across a
    band about the loop, which the settled loop never leaves by more than a
    few mm.  They alternate sides from one sample to the next: samples lie a
    small fraction of the GP's length scale apart, so this holds both sides
    as well as a copy on each side (measured on "U" and "T": the same paths
    within 0.1 mm) with half the copies, and the cost of every evaluation of
    ``f`` grows with its samples.  Where the path does not move (repeated
    samples) no copy is made.

    Parameters
    ----------
    npos : list of ndarray (n_k, 2)
        Normalised periodic pair of each demonstration.
    zs : list of ndarray (n_k, m)
        Tracked coordinates.
    band : float
        Offset in normalised units (the RMS radius is 1).

    Returns
    -------
    p : ndarray (N, 2)
    z : ndarray (N, m)
    """
    ps, out = [np.concatenate(npos)], [np.concatenate(zs)]
    if band > 0:
        for p, z in zip(npos, zs):
            t = np.gradient(p, axis=0) if len(p) > 1 else np.zeros_like(p)
            norm = np.linalg.norm(t, axis=-1)
            keep = norm > 1e-12 * max(1.0, float(np.abs(p).max()))
            side = np.where(np.arange(int(keep.sum())) % 2 == 0, 1.0, -1.0)[:, None]
            nrm = np.column_stack([-t[keep, 1], t[keep, 0]]) / norm[keep, None]
            ps.append(p[keep] + band * side * nrm)
            out.append(z[keep])
    return np.concatenate(ps), np.concatenate(out)


def _inner_point(npos, n=48, max_curve=400):
    """Initial centre: the interior point about which the loop is most star-shaped.

    Among interior grid points, minimise :func:`~periodic_ds.geometry.angular_backtracking`
    of the first demonstration (0 where every ray from the point crosses the
    loop once, so the radial energy needs no rotation), breaking near-ties by
    the largest distance to the demonstration (normalised units).
    """
    from scipy.spatial import cKDTree

    x = np.concatenate(npos)
    lo, hi = x.min(0), x.max(0)
    axes = [np.linspace(lo[k], hi[k], n) for k in range(2)]
    grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
    curve = npos[0][:: max(1, len(npos[0]) // max_curve)]
    inside = np.abs(winding_number(grid, curve)) >= 0.5
    if not inside.any():
        warnings.warn("no interior point found; starting the centre at the mean", stacklevel=3)
        return np.zeros(2)
    cand = grid[inside]
    dist = cKDTree(x).query(cand)[0]
    back = angular_backtracking(cand, curve)
    # losing all clearance costs as much as 0.3 turns of backtracking
    score = back + 0.3 * (1.0 - dist / dist.max())
    return cand[np.argmin(score)]


def _validation_score(energy, data, level):
    """Geometric validation of a trained energy (lower is better)."""
    with torch.no_grad():
        dev = float((energy(data.x) - level).abs().mean() / level)
        wrong = (data.grid_sign * (energy(data.grid) - level) <= 0).double()
        inside = data.grid_sign < 0
        wrong_in = float(wrong[inside].mean()) if inside.any() else 0.0
        wrong_out = float(wrong[~inside].mean()) if (~inside).any() else 0.0
    _, g = energy.energy_and_gradient(data.x)
    inward = float(((g * data.normals).sum(-1) < 0).double().mean())
    score = dev + wrong_in + wrong_out + inward
    return {"level_error": dev, "grid_wrong_inside": wrong_in, "grid_wrong_outside": wrong_out,
            "inward_gradient": inward, "score": score}


def _turns(curve):
    """Number of times a closed curve winds around its area centroid."""
    c = area_centroid(curve)
    return abs(float(winding_number(c[None], curve)[0]))


def _frame(positions, plane):
    """Origin ``(D,)`` and orthonormal basis ``(D, D)`` whose first two columns span the periodic plane.

    Planar data keeps the identity.  ``plane="pca"``: principal axes of the
    positions by decreasing spread, the first axis' largest component made
    positive and the basis right-handed.  A pair of indices: those axes,
    then the others in order (the basis is a permutation; it need not be
    right-handed).
    """
    dim = positions.shape[1]
    if dim == 2:
        return np.zeros(2), np.eye(2)
    if isinstance(plane, str):
        origin = positions.mean(0)
        _, _, vt = np.linalg.svd(positions - origin, full_matrices=True)
        basis = vt.T.copy()
        for k in range(dim):  # a deterministic sign per axis
            if basis[np.argmax(np.abs(basis[:, k])), k] < 0:
                basis[:, k] *= -1
        if np.linalg.det(basis) < 0:
            basis[:, -1] *= -1
        return origin, basis
    pair = [int(i) for i in plane]
    if not all(0 <= i < dim for i in pair):
        raise ValueError(f"plane indices {pair} out of range for {dim}-D data")
    order = pair + [i for i in range(dim) if i not in pair]
    return np.zeros(dim), np.eye(dim)[:, order]

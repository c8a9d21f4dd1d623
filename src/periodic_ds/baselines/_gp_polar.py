"""Polar-coordinate Gaussian-process limit cycle (radius as a function of angle)."""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, ExpSineSquared, WhiteKernel

from ..geometry import angular_backtracking, area_centroid
from ..integrate import rk4
from ._common import as_demo_list, check_points, check_rollout_args, require_fitted

__all__ = ["GPPeriodic", "StarShapeWarning"]

_TWO_PI = 2.0 * np.pi


class StarShapeWarning(UserWarning):
    """The demonstration is not star-shaped about the chosen centre.

    Some ray from the centre crosses it more than once, so the radius is not
    a function of the angle and :class:`GPPeriodic` averages the branches.
    """


class _CircularGP:
    r"""GP regression of a scalar on an angle with a ``2π``-periodic kernel.

    ``k(φ, φ') = σ² exp(−2 sin²((φ − φ')/2) / ℓ²) + σ_n² δ``: scikit-learn's
    ``ExpSineSquared`` with the periodicity fixed to ``2π``, times a
    ``ConstantKernel``, plus a ``WhiteKernel``; ``σ, ℓ, σ_n`` maximise the
    marginal likelihood.  Targets are standardised (mean ``m``, scale ``s``)
    before the fit, and ``σ_n² >= 1e-6`` (noise at least 0.1% of the target
    spread: on clean data the likelihood would push it to zero, making ``K``
    ill-conditioned and the optimiser slow, for no gain in accuracy); the posterior mean and its angle derivative are

    .. math::

        \mu(φ) = m + s\,k_*(φ)^\top α, \qquad
        \mu'(φ) = s \sum_t σ² e^{−2\sin²(Δ_t/2)/ℓ²}\,(−\sin Δ_t / ℓ²)\, α_t,
        \quad Δ_t = φ − φ_t,

    with ``α = (K + σ_n² I)⁻¹ (y − m)/s`` (scikit-learn's ``alpha_``).
    """

    def __init__(self, n_restarts: int, random_state):
        kernel = (ConstantKernel(1.0, (1e-3, 1e3))
                  * ExpSineSquared(length_scale=1.0, periodicity=_TWO_PI,
                                   length_scale_bounds=(1e-2, 1e2), periodicity_bounds="fixed")
                  + WhiteKernel(1e-3, (1e-6, 1.0)))
        self.gp = GaussianProcessRegressor(kernel, alpha=1e-10, normalize_y=False,
                                           n_restarts_optimizer=n_restarts, random_state=random_state)

    def fit(self, phi: np.ndarray, y: np.ndarray) -> _CircularGP:
        self.mean = float(y.mean())
        self.scale = float(max(y.std(), 1e-3 * abs(self.mean), 1e-12))
        with warnings.catch_warnings():
            # clean data drive the noise level to its lower bound: expected, not a problem
            warnings.simplefilter("ignore", ConvergenceWarning)
            self.gp.fit(phi[:, None], (y - self.mean) / self.scale)
        k = self.gp.kernel_
        self.amplitude2 = float(k.k1.k1.constant_value)
        self.length_scale = float(k.k1.k2.length_scale)
        self.noise2 = float(k.k2.noise_level)
        self.phi_train = self.gp.X_train_[:, 0].copy()
        self.alpha = np.asarray(self.gp.alpha_, float).reshape(-1)
        return self

    def predict(self, phi: np.ndarray, derivative: bool = False):
        """Posterior mean ``(...) -> (...)`` (and its derivative in ``φ``)."""
        delta = phi[..., None] - self.phi_train  # (..., n)
        ks = self.amplitude2 * np.exp(-2.0 * np.sin(0.5 * delta) ** 2 / self.length_scale**2)
        value = self.mean + self.scale * (ks @ self.alpha)
        if not derivative:
            return value
        dks = ks * (-np.sin(delta) / self.length_scale**2)
        return value, self.scale * (dks @ self.alpha)


class GPPeriodic(BaseEstimator):
    r"""Limit cycle in polar coordinates with a GP radius profile ``ρ*(φ)``.

    About a fixed centre ``c`` a point is ``x = c + ρ (cos φ, sin φ)``.  A
    Gaussian process learns the demonstrated radius as a function of the
    angle, ``ρ*(φ)``, and (optionally) a second one the demonstrated angular
    speed ``ω(φ)``.  The autonomous system is

    .. math::

        \dot\varphi = \omega(\varphi), \qquad
        \dot\rho = \kappa\,\rho^{*\prime}(\varphi)\,\omega(\varphi) - k\,(\rho - \rho^*(\varphi)),

        \dot x = \dot\rho\,(\cos\varphi, \sin\varphi) + \rho\,\dot\varphi\,(-\sin\varphi, \cos\varphi),

    with ``κ = 1`` (``feedforward=True``) or ``0``.  With the feed-forward
    term the radial error ``e = ρ − ρ*(φ)`` obeys ``ė = −k e`` exactly, so every
    trajectory (except from the centre itself) converges exponentially onto
    the curve ``ρ = ρ*(φ)`` and then travels along it with the demonstrated
    angular speed.  Without it (``κ = 0``, the plain
    ``ρ̇ = −k (ρ − ρ*(φ))``) the limit cycle lags behind ``ρ*`` by about
    ``ρ*′ ω / k``.

    Only planar (2-D) motion, and only shapes that every ray from ``c``
    crosses once (star-shaped about ``c``); :meth:`fit` measures the
    violation (``backtracking_``) and warns.

    Parameters
    ----------
    center : None, "centroid", "mean" or array_like of shape (2,), default=None
        The centre ``c``: None or "centroid" is the area centroid of the
        demonstration (:func:`periodic_ds.geometry.area_centroid`, averaged
        over demonstrations), "mean" the mean of the samples, or a point.
    gain : float, default=3.0
        Radial convergence rate ``k`` (1/s).
    feedforward : bool, default=True
        Include the term ``ρ*′(φ) ω(φ)`` in ``ρ̇`` (see above).
    angular_speed : {"gp", "mean"}, default="gp"
        ``ω(φ)``: a second GP of the demonstrated ``φ̇`` on ``φ`` (reproduces
        the timing along the loop), or the constant mean angular speed.
    min_speed_fraction : float, default=0.1
        ``|ω(φ)|`` is floored at this fraction of the mean demonstrated
        ``|φ̇|``, so the motion never stops or reverses (its sign is always
        the demonstrated direction of rotation).
    max_points : int, default=200
        Most GP training samples; longer data are subsampled evenly.
    backtracking_tol : float, default=0.05
        Warn (:class:`StarShapeWarning`) when ``backtracking_`` exceeds it
        (a fraction of a turn).  Position noise comparable to the sample
        spacing makes the angle jitter back by about 1% of a turn on a
        star-shaped loop, hence the 5% default.
    n_restarts_optimizer : int, default=0
        Extra random restarts of the kernel hyperparameter optimiser.
    random_state : int, numpy.random.RandomState or None, default=None
        Seeds those restarts (with 0 restarts the fit is deterministic).

    Attributes
    ----------
    center_ : ndarray of shape (2,)
        ``c``.
    backtracking_ : float
        :func:`periodic_ds.geometry.angular_backtracking` of the
        demonstrations about ``c`` (the largest over demonstrations): the
        fraction of a turn the angle goes backwards, 0 when star-shaped.
    direction_ : float
        ``+1`` counter-clockwise, ``−1`` clockwise.
    mean_angular_speed_ : float
        Mean demonstrated ``|φ̇|`` (rad/s).
    period_ : float
        ``2π`` over the mean angular speed (s), the period of the mean-speed
        cycle.
    radius_gp_ : sklearn.gaussian_process.GaussianProcessRegressor
        The fitted GP of the standardised radius on ``φ`` (input shape (n, 1)).
    speed_gp_ : GaussianProcessRegressor or None
        The GP of the standardised ``|φ̇|`` (None with ``angular_speed="mean"``).
    demonstrations_ : list of ndarray of shape (n_k, 2)
    n_features_in_ : int
        2.

    Notes
    -----
    *Kernel.*  Both GPs use ``ExpSineSquared`` on the angle with its
    periodicity fixed to ``2π``.  This is the same kernel as an RBF on the
    unit-circle embedding ``u = (cos φ, sin φ)``, because
    ``‖u − u'‖² = 4 sin²((φ − φ')/2)``: ``exp(−‖u − u'‖²/(2ℓ²)) =
    exp(−2 sin²((φ − φ')/2)/ℓ²)``.  Working on the scalar angle keeps the
    input 1-D, makes ``ρ*`` exactly ``2π``-periodic (continuous across
    ``±π``) and gives ``ρ*′(φ)`` for the feed-forward term in closed form.
    ``ℓ`` is an angle (rad): near ``Δ = 0`` the kernel is
    ``≈ exp(−Δ²/(2ℓ²))``.

    *Training targets.*  ``ρ_t = |x_t − c|``, ``φ_t = atan2``, and
    ``φ̇_t = ((x_t − c) × v_t) / ρ_t²`` from the demonstrated velocities.

    Examples
    --------
    >>> from periodic_ds import datasets
    >>> from periodic_ds.baselines import GPPeriodic
    >>> demo = datasets.synthetic("ellipse", noise=0.0)
    >>> model = GPPeriodic(random_state=0).fit(demo)
    >>> model.velocity([[0.2, 0.0], [0.0, 0.4]]).shape
    (2, 2)
    """

    def __init__(self, center=None, gain=3.0, feedforward=True, angular_speed="gp",
                 min_speed_fraction=0.1, max_points=200, backtracking_tol=0.05,
                 n_restarts_optimizer=0, random_state=None):
        self.center = center
        self.gain = gain
        self.feedforward = feedforward
        self.angular_speed = angular_speed
        self.min_speed_fraction = min_speed_fraction
        self.max_points = max_points
        self.backtracking_tol = backtracking_tol
        self.n_restarts_optimizer = n_restarts_optimizer
        self.random_state = random_state

    # ------------------------------------------------------------ params
    def _check_params(self):
        def number(name, positive):
            value = getattr(self, name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                v = np.nan
            if not (np.isfinite(v) and (v > 0 if positive else v >= 0)):
                raise ValueError(f"{name} must be a {'positive' if positive else 'non-negative'} "
                                 f"finite number, got {value!r}")

        number("gain", True)
        number("min_speed_fraction", False)
        number("backtracking_tol", False)
        for name, low in (("max_points", 10), ("n_restarts_optimizer", 0)):
            value = getattr(self, name)
            if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer))
                    or value < low):
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.angular_speed not in ("gp", "mean"):
            raise ValueError(f"angular_speed must be 'gp' or 'mean', got {self.angular_speed!r}")

    def _resolve_center(self, pos):
        c = self.center
        if c is None or (isinstance(c, str) and c == "centroid"):
            return np.mean([area_centroid(p) for p in pos], axis=0)
        if isinstance(c, str):
            if c == "mean":
                return np.concatenate(pos).mean(axis=0)
            raise ValueError(f"center must be None, 'centroid', 'mean' or a point, got {c!r}")
        try:
            arr = np.asarray(c, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            arr = np.full(1, np.nan)
        if arr.shape != (2,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"center must be a finite point of shape (2,), got {c!r}")
        return arr

    # --------------------------------------------------------------- fit
    def fit(self, demonstrations, y=None):
        """Fit ``ρ*(φ)`` (and ``ω(φ)``) about the centre.

        Parameters
        ----------
        demonstrations : Demonstration, list of Demonstration, or ndarray of shape (n, 2)
            Planar demonstrations of one loop (an array is taken as positions
            sampled at ``dt = 0.02``).
        y : ignored

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Invalid hyperparameters or demonstrations (not 2-D, fewer than 20
            points, NaN, ...), a sample at the centre, or a centre the
            demonstration does not go around.

        Warns
        -----
        StarShapeWarning (a UserWarning)
            When ``backtracking_ > backtracking_tol``.
        """
        self._check_params()
        demos = as_demo_list(demonstrations, type(self).__name__, dim=2)
        pos = [np.asarray(d.positions, float) for d in demos]
        center = self._resolve_center(pos)
        scale = max(float(np.linalg.norm(np.ptp(np.concatenate(pos), axis=0))), 1e-300)

        phis, rhos, omegas, turns = [], [], [], []
        for d, p in zip(demos, pos):
            rel = p - center
            rho = np.hypot(rel[:, 0], rel[:, 1])
            if rho.min() < 1e-9 * scale:
                raise ValueError(f"demonstration {d.name!r} passes through the centre {center}; "
                                 "choose another center")
            v = np.asarray(d.velocities, float)
            phi = np.arctan2(rel[:, 1], rel[:, 0])
            phis.append(phi)
            rhos.append(rho)
            omegas.append((rel[:, 0] * v[:, 1] - rel[:, 1] * v[:, 0]) / rho**2)
            turns.append(float(np.sum(np.angle(np.exp(1j * np.diff(phi))))) / _TWO_PI)
        turns = np.array(turns)
        if np.any(np.abs(turns) < 0.5) or len(set(np.sign(turns))) > 1:
            raise ValueError(
                f"the demonstrations do not go around the centre {np.round(center, 6).tolist()} "
                f"(turns about it: {np.round(turns, 2).tolist()}); GPPeriodic needs a centre "
                "inside the loop, all demonstrations turning the same way"
            )
        direction = float(np.sign(turns[0]))
        backtracking = float(max(angular_backtracking(center[None, :], p)[0] for p in pos))
        if backtracking > float(self.backtracking_tol):
            warnings.warn(
                f"the demonstration is not star-shaped about the centre "
                f"{np.round(center, 4).tolist()}: its angle backtracks by {backtracking:.3g} of a "
                f"turn (> backtracking_tol={float(self.backtracking_tol):g}); rays from the centre "
                "cross it more than once and GPPeriodic will average the branches",
                StarShapeWarning, stacklevel=2)

        phi = np.concatenate(phis)
        rho = np.concatenate(rhos)
        omega = direction * np.concatenate(omegas)  # positive in the demonstrated sense
        keep = np.unique(np.linspace(0, phi.size - 1, min(int(self.max_points), phi.size)).round().astype(int))
        radius_gp = _CircularGP(int(self.n_restarts_optimizer), self.random_state).fit(phi[keep], rho[keep])
        mean_speed = float(np.mean(np.abs(omega)))
        if self.angular_speed == "gp":
            speed_gp = _CircularGP(int(self.n_restarts_optimizer), self.random_state).fit(
                phi[keep], omega[keep])
        else:
            speed_gp = None

        self.center_ = center
        self.backtracking_ = backtracking
        self.direction_ = direction
        self.mean_angular_speed_ = mean_speed
        self.period_ = _TWO_PI / mean_speed
        self._radius = radius_gp
        self._speed = speed_gp
        self.radius_gp_ = radius_gp.gp
        self.speed_gp_ = None if speed_gp is None else speed_gp.gp
        self._min_radius = 1e-3 * float(rho.mean())
        self.demonstrations_ = pos
        self.n_features_in_ = 2
        return self

    # -------------------------------------------------------- evaluation
    def star_shaped_violation(self, center=None) -> float:
        """Angular backtracking of the demonstrations about a centre.

        Parameters
        ----------
        center : array_like of shape (2,), optional
            Default: the fitted ``center_`` (then equal to ``backtracking_``).

        Returns
        -------
        float
            ``max_k B_k(c)`` with ``B`` of
            :func:`periodic_ds.geometry.angular_backtracking`: 0 when every
            ray from ``c`` crosses each demonstration once.
        """
        require_fitted(self, "center_")
        c = self.center_ if center is None else check_points(center, 2, "center").reshape(2)
        return float(max(angular_backtracking(c[None, :], p)[0] for p in self.demonstrations_))

    def _omega(self, phi: np.ndarray) -> np.ndarray:
        floor = float(self.min_speed_fraction) * self.mean_angular_speed_
        if self._speed is None:
            mag = np.full(phi.shape, self.mean_angular_speed_)
        else:
            mag = np.maximum(self._speed.predict(phi), floor)
        return self.direction_ * mag

    def target_radius(self, phi) -> np.ndarray:
        """Learned radius ``ρ*(φ)``, ``(...) -> (...)`` (floored at 0.1% of the mean radius)."""
        require_fitted(self, "center_")
        phi = np.asarray(phi, dtype=float)
        return np.maximum(self._radius.predict(phi), self._min_radius)

    def angular_velocity(self, phi) -> np.ndarray:
        """Angular velocity ``ω(φ)`` (rad/s, signed), ``(...) -> (...)``."""
        require_fitted(self, "center_")
        return self._omega(np.asarray(phi, dtype=float))

    def _field(self, x: np.ndarray) -> np.ndarray:
        rel = x - self.center_
        rho = np.hypot(rel[..., 0], rel[..., 1])
        phi = np.arctan2(rel[..., 1], rel[..., 0])  # 0 at the centre itself
        target, slope = self._radius.predict(phi, derivative=True)
        low = target < self._min_radius
        target = np.where(low, self._min_radius, target)
        slope = np.where(low, 0.0, slope)
        omega = self._omega(phi)
        rho_dot = -float(self.gain) * (rho - target)
        if self.feedforward:
            rho_dot = rho_dot + slope * omega
        c, s = np.cos(phi), np.sin(phi)
        tangential = rho * omega
        return np.stack([rho_dot * c - tangential * s, rho_dot * s + tangential * c], axis=-1)

    def velocity(self, x) -> np.ndarray:
        """Velocity ``ẋ(x)`` of the limit-cycle system, ``(..., 2) -> (..., 2)``.

        Finite for every finite ``x`` (at the centre itself the angle is
        taken as 0); NaN or infinite input raises ``ValueError``.
        """
        require_fitted(self, "center_")
        return self._field(check_points(x, 2, "x"))

    def rollout(self, x0, t_max=30.0, dt=0.02, method="rk4") -> np.ndarray:
        """Integrate the system from one or many start points at once.

        Parameters
        ----------
        x0 : array_like of shape (m, 2) or (2,)
        t_max : float, default=30.0
            Duration (s).
        dt : float, default=0.02
            Fixed step (s).
        method : {"rk4", "euler"}, default="rk4"

        Returns
        -------
        ndarray of shape (m, n_steps + 1, 2), or (n_steps + 1, 2) for a start
        of shape (2,); ``n_steps = round(t_max / dt)``.
        """
        require_fitted(self, "center_")
        xs, single, n_steps = check_rollout_args(x0, 2, t_max, dt)
        traj = rk4(self._field, xs, float(dt), n_steps, method=method)
        return traj[0] if single else traj

"""Rhythmic dynamic movement primitive (Ijspeert et al., 2013)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.base import BaseEstimator

from ..datasets import estimate_period_seconds as _period_seconds
from ._common import as_demo_list, check_points, check_rollout_args, require_fitted

__all__ = ["RhythmicDMP", "estimate_period_seconds"]

_TWO_PI = 2.0 * np.pi


# --------------------------------------------------------------------------
# period estimation
# --------------------------------------------------------------------------


def estimate_period_seconds(demo) -> float:
    """Period (s) of a looping :class:`~periodic_ds.datasets.Demonstration`, for the phase oscillator.

    :func:`periodic_ds.datasets.estimate_period_seconds` at the
    demonstration's nominal step ``dt``, with its autocorrelation fallback
    (``fallback=True``), and strict: the DMP cannot be fitted without a
    period of at least 4 samples.

    Raises
    ------
    ValueError
        When no repeating pattern is found, or the period is shorter than
        4 samples.
    """
    period = _period_seconds(demo.positions, demo.dt, fallback=True)
    if not np.isfinite(period):
        raise ValueError(
            f"could not estimate the period of demonstration {demo.name!r} ({demo.n_points} "
            "points): no repeating pattern found (lag-difference and autocorrelation "
            "estimates both failed). A rhythmic DMP needs a periodic motion drawn at least "
            "~1.25 times; pass period=<seconds> to override."
        )
    if period / demo.dt < 4:
        raise ValueError(
            f"demonstration {demo.name!r}: estimated period of {period / demo.dt:.3g} samples is too "
            "short to learn a forcing term from (need at least 4 samples per period)"
        )
    return float(period)


# --------------------------------------------------------------------------
# the DMP
# --------------------------------------------------------------------------


class RhythmicDMP(BaseEstimator):
    r"""Rhythmic dynamic movement primitive (Ijspeert et al., 2013).

    A phase oscillator and, per coordinate ``j``, a critically damped
    spring-damper (the *transformation system*) driven by a learned periodic
    forcing term:

    .. math::

        \tau \dot\varphi = 1, \qquad
        \tau \dot z_j = \alpha_z \big(\beta_z (g_j - y_j) - z_j\big) + f_j(\varphi), \qquad
        \tau \dot y_j = z_j,

    with ``τ = 1/Ω = T/(2π)`` (so ``φ̇ = Ω``) and

    .. math::

        f_j(\varphi) = \frac{\sum_i \psi_i(\varphi)\, w_{ij}}{\sum_i \psi_i(\varphi)}\, r_j,
        \qquad \psi_i(\varphi) = \exp\big(h (\cos(\varphi - c_i) - 1)\big),

    ``c_i = 2π i / N`` (``i = 0..N−1``) equally spaced von Mises basis
    functions.  The anchor ``g`` is the mean of the demonstrated positions
    (the centre of the oscillation) and ``r`` the amplitude.

    Parameters
    ----------
    n_basis : int, default=50
        Number ``N`` of basis functions (>= 2).
    alpha_z : float, default=25.0
        Damping gain ``α_z > 0``.
    beta_z : float or None, default=None
        Stiffness ``β_z > 0``; None means ``α_z / 4`` (critical damping).
    h : float or None, default=None
        Width (concentration) of the von Mises basis; None means
        ``2.5 · n_basis``.  Near its centre ``ψ_i ≈ exp(−h (φ − c_i)² / 2)``, a
        Gaussian of standard deviation ``1/√h`` radians: with the default
        this is ``0.71×`` the spacing ``2π/N`` of the centres, so neighbouring
        basis functions overlap enough for a smooth ``f``.
    period : float or None, default=None
        Period ``T`` in seconds.  None (the intended use) estimates it from
        the data with :func:`estimate_period_seconds` (sub-sample refined,
        with an autocorrelation fallback; the median over the
        demonstrations); a value overrides the estimate.
    amplitude : {"unit", "demo"}, default="unit"
        ``r = 1``, or ``r_j`` = half the peak-to-peak range of coordinate
        ``j`` in the demonstrations.  Only the scaling of the weights
        depends on it, not the reproduction; after fitting, multiplying
        ``amplitude_`` by ``s`` scales the steady oscillation ``y − g`` by
        ``s`` (the transformation system is linear in ``f``).
    regression : {"ridge", "lwr"}, default="ridge"
        How the weights are fitted to the target forcing term: ridge least
        squares on the normalised features ``ψ_i / Σ_k ψ_k`` (exact fit of
        the model above), or locally weighted regression, the classical DMP
        rule ``w_ij = Σ_t ψ_i(φ_t) f_tj / (r_j Σ_t ψ_i(φ_t))`` (a smoother).
    ridge : float, default=1e-6
        Ridge regularisation ``λ``, relative to the mean diagonal of the
        normal matrix (used with ``regression="ridge"``).

    Attributes
    ----------
    period_ : float
        Period ``T`` (s), estimated or given.
    omega_ : float
        ``Ω = 2π / T`` (rad/s).
    tau_ : float
        ``τ = 1 / Ω`` (s).
    goal_ : ndarray of shape (d,)
        Anchor ``g``.
    amplitude_ : ndarray of shape (d,)
        ``r``.
    beta_z_, h_ : float
        Resolved ``β_z`` and ``h``.
    centers_ : ndarray of shape (n_basis,)
        Basis centres ``c_i`` (rad).
    weights_ : ndarray of shape (n_basis, d)
        ``w_ij``.
    forcing_rmse_ : float
        RMS error of the fitted forcing term on the training targets,
        divided by their RMS.
    phases_ : list of ndarray of shape (n_k,)
        Phase (rad, in ``[0, 2π)``) assigned to each demonstrated sample.
    demonstrations_ : list of ndarray of shape (n_k, d)
        Demonstrated positions.
    n_features_in_ : int
        ``d``.

    Notes
    -----
    *Phase of the data.*  The first demonstration has phase
    ``φ(t) = Ω (t − t_0)``; every further demonstration is shifted so that
    its first sample gets the phase of the nearest sample of the first one.

    *Target forcing term.*  From positions ``y``, velocities ``ẏ`` (the
    demonstration's) and accelerations ``ÿ`` (second-order finite
    differences of ``ẏ`` in time):
    ``f_target = τ² ÿ − α_z (β_z (g − y) − τ ẏ)``.

    *Not autonomous.*  The state is ``(φ, y, z)``: the same position is
    visited with different velocities at different phases, so there is no
    velocity field ``ẏ = v(y)`` and this class deliberately has no
    ``velocity(x)`` method; use :meth:`rollout`.

    Examples
    --------
    >>> from periodic_ds import datasets
    >>> from periodic_ds.baselines import RhythmicDMP
    >>> demo = datasets.synthetic("ellipse", noise=0.0)
    >>> dmp = RhythmicDMP().fit(demo)
    >>> round(dmp.period_, 3)
    4.0
    >>> dmp.rollout(demo.positions[0], t_max=8.0, dt=0.02).shape
    (401, 2)
    """

    def __init__(self, n_basis=50, alpha_z=25.0, beta_z=None, h=None, period=None,
                 amplitude="unit", regression="ridge", ridge=1e-6):
        self.n_basis = n_basis
        self.alpha_z = alpha_z
        self.beta_z = beta_z
        self.h = h
        self.period = period
        self.amplitude = amplitude
        self.regression = regression
        self.ridge = ridge

    # ------------------------------------------------------------ params
    def _check_params(self):
        nb = self.n_basis
        if isinstance(nb, (bool, np.bool_)) or not isinstance(nb, (int, np.integer)) or nb < 2:
            raise ValueError(f"n_basis must be an integer >= 2, got {nb!r}")
        for name in ("alpha_z", "beta_z", "h", "period"):
            value = getattr(self, name)
            if name != "alpha_z" and value is None:
                continue
            try:
                ok = np.isfinite(float(value)) and float(value) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"{name} must be a positive finite number"
                                 f"{'' if name == 'alpha_z' else ' or None'}, got {value!r}")
        if self.amplitude not in ("unit", "demo"):
            raise ValueError(f"amplitude must be 'unit' or 'demo', got {self.amplitude!r}")
        if self.regression not in ("ridge", "lwr"):
            raise ValueError(f"regression must be 'ridge' or 'lwr', got {self.regression!r}")
        try:
            ok = np.isfinite(float(self.ridge)) and float(self.ridge) >= 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"ridge must be a non-negative number, got {self.ridge!r}")

    # --------------------------------------------------------------- fit
    def fit(self, demonstrations, y=None):
        """Estimate the period and learn the forcing term.

        Parameters
        ----------
        demonstrations : Demonstration, list of Demonstration, or ndarray of shape (n, d)
            One or several demonstrations of the same rhythmic motion, any
            dimension ``d >= 1`` (an array is taken as positions sampled at
            ``dt = 0.02``).
        y : ignored

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Invalid hyperparameters, invalid demonstrations (fewer than 20
            points, NaN, mixed dimensions: ``DemonstrationError``), or no
            period found in the data.
        """
        self._check_params()
        demos = as_demo_list(demonstrations, type(self).__name__)
        n_basis = int(self.n_basis)
        alpha = float(self.alpha_z)
        beta = alpha / 4.0 if self.beta_z is None else float(self.beta_z)
        h = 2.5 * n_basis if self.h is None else float(self.h)

        if self.period is None:
            period = float(np.median([estimate_period_seconds(d) for d in demos]))
        else:
            period = float(self.period)
        omega = _TWO_PI / period
        tau = 1.0 / omega

        pos = [np.asarray(d.positions, float) for d in demos]
        allpos = np.concatenate(pos)
        goal = allpos.mean(axis=0)
        if self.amplitude == "demo":
            amp = 0.5 * np.ptp(allpos, axis=0)
            amp = np.where(amp > 0, amp, 1.0)
        else:
            amp = np.ones(allpos.shape[1])

        # phases: first demo from 0, the others aligned on it by nearest point
        phases = [np.mod(omega * (demos[0].times - demos[0].times[0]), _TWO_PI)]
        tree0 = cKDTree(pos[0])
        for d, p in zip(demos[1:], pos[1:]):
            offset = phases[0][tree0.query(p[0])[1]]
            phases.append(np.mod(offset + omega * (d.times - d.times[0]), _TWO_PI))

        targets = []
        for d, p in zip(demos, pos):
            vel = np.asarray(d.velocities, float)
            acc = np.gradient(vel, np.asarray(d.times, float), axis=0, edge_order=2)
            targets.append(tau**2 * acc - alpha * (beta * (goal - p) - tau * vel))
        f_target = np.concatenate(targets)  # (n, d)
        phi = np.concatenate(phases)  # (n,)

        centers = _TWO_PI * np.arange(n_basis) / n_basis
        psi = np.exp(h * (np.cos(phi[:, None] - centers[None, :]) - 1.0))  # (n, N)
        if self.regression == "ridge":
            feats = psi / psi.sum(axis=1, keepdims=True)
            gram = feats.T @ feats
            lam = float(self.ridge) * np.trace(gram) / n_basis
            weights = np.linalg.solve(gram + lam * np.eye(n_basis), feats.T @ (f_target / amp))
        else:
            mass = psi.sum(axis=0)  # (N,)
            weights = (psi.T @ f_target) / (np.maximum(mass, 1e-300)[:, None] * amp[None, :])

        self.period_ = period
        self.omega_ = omega
        self.tau_ = tau
        self.beta_z_ = beta
        self.h_ = h
        self.goal_ = goal
        self.amplitude_ = amp
        self.centers_ = centers
        self.weights_ = weights
        self.phases_ = phases
        self.demonstrations_ = pos
        self.n_features_in_ = int(allpos.shape[1])
        self._tree = cKDTree(allpos)
        self._tree_phase = phi
        resid = self._forcing(phi) - f_target
        self.forcing_rmse_ = float(np.sqrt(np.mean(resid**2)) / max(np.sqrt(np.mean(f_target**2)), 1e-300))
        return self

    # -------------------------------------------------------- evaluation
    def _forcing(self, phase: np.ndarray) -> np.ndarray:
        psi = np.exp(self.h_ * (np.cos(phase[..., None] - self.centers_) - 1.0))  # (..., N)
        return (psi @ self.weights_) / psi.sum(axis=-1, keepdims=True) * self.amplitude_

    def forcing(self, phase) -> np.ndarray:
        """Learned forcing term ``f(φ)``, ``(...) -> (..., d)``.

        Parameters
        ----------
        phase : array_like of shape (...)
            Phase in radians (any real value; ``f`` is ``2π``-periodic).

        Returns
        -------
        ndarray of shape (..., d)
        """
        require_fitted(self, "weights_")
        phase = np.asarray(phase, dtype=float)
        if not np.all(np.isfinite(phase)):
            raise ValueError("phase contains NaN or infinite values")
        return self._forcing(phase)

    def phase_of(self, x) -> np.ndarray:
        """Phase of the demonstrated sample nearest to each point, ``(..., d) -> (...)``.

        This is the phase :meth:`rollout` starts from.  On a self-crossing
        curve the nearest sample near the crossing may belong to either
        branch.
        """
        require_fitted(self, "weights_")
        arr = check_points(x, self.n_features_in_, "x")
        idx = self._tree.query(arr.reshape(-1, arr.shape[-1]))[1]
        return self._tree_phase[idx].reshape(arr.shape[:-1])

    def rollout(self, x0, t_max=30.0, dt=0.02, method="rk4", phase0=None) -> np.ndarray:
        """Integrate the DMP from one or many start positions at once.

        Each start is ``y(0) = x0``, ``z(0) = 0`` (zero velocity) and
        ``φ(0)`` = the phase of the demonstrated sample nearest to ``x0``
        (:meth:`phase_of`), so a start on the demonstration continues it
        where it is.  The joint state ``(φ, y, z)`` is integrated with a
        fixed step, batched over starts and coordinates; each step ``dt`` is
        split into ``ceil(dt·|λ|_max / 0.5)`` sub-steps, ``|λ|_max`` the
        largest eigenvalue modulus of the transformation system
        (``≈ α_z / (2τ)``), so the explicit scheme stays stable for fast
        rhythms.

        Parameters
        ----------
        x0 : array_like of shape (m, d) or (d,)
        t_max : float, default=30.0
            Duration (s).
        dt : float, default=0.02
            Output step (s).
        method : {"rk4", "euler"}, default="rk4"
        phase0 : array_like of shape (m,) or float, optional
            Start phase(s) overriding the nearest-sample rule.

        Returns
        -------
        ndarray of shape (m, n_steps + 1, d), or (n_steps + 1, d) for a start
        of shape (d,); ``n_steps = round(t_max / dt)``.
        """
        require_fitted(self, "weights_")
        if method not in ("rk4", "euler"):
            raise ValueError(f"method must be 'rk4' or 'euler', got {method!r}")
        xs, single, n_steps = check_rollout_args(x0, self.n_features_in_, t_max, dt)
        dt = float(dt)
        m = xs.shape[0]
        if phase0 is None:
            phi = self.phase_of(xs)
        else:
            phi = np.broadcast_to(np.asarray(phase0, dtype=float), (m,)).copy()
            if not np.all(np.isfinite(phi)):
                raise ValueError("phase0 contains NaN or infinite values")

        alpha, beta, tau = float(self.alpha_z), self.beta_z_, self.tau_
        system = np.array([[0.0, 1.0 / tau], [-alpha * beta / tau, -alpha / tau]])
        lam = float(np.abs(np.linalg.eigvals(system)).max())
        n_sub = max(1, int(np.ceil(dt * lam / 0.5)))
        hstep = dt / n_sub
        goal, omega = self.goal_, self.omega_

        def deriv(phase, y, z):
            return (omega * np.ones_like(phase), z / tau,
                    (alpha * (beta * (goal - y) - z) + self._forcing(phase)) / tau)

        y = xs.copy()
        z = np.zeros_like(y)
        out = np.empty((m, n_steps + 1, xs.shape[1]))
        out[:, 0] = y
        for k in range(n_steps):  # sequential in time, batched over starts
            for _ in range(n_sub):
                if method == "euler":
                    dp, dy, dz = deriv(phi, y, z)
                    phi, y, z = phi + hstep * dp, y + hstep * dy, z + hstep * dz
                else:
                    k1 = deriv(phi, y, z)
                    k2 = deriv(phi + 0.5 * hstep * k1[0], y + 0.5 * hstep * k1[1], z + 0.5 * hstep * k1[2])
                    k3 = deriv(phi + 0.5 * hstep * k2[0], y + 0.5 * hstep * k2[1], z + 0.5 * hstep * k2[2])
                    k4 = deriv(phi + hstep * k3[0], y + hstep * k3[1], z + hstep * k3[2])
                    phi = phi + hstep / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                    y = y + hstep / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
                    z = z + hstep / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            phi = np.mod(phi, _TWO_PI)
            out[:, k + 1] = y
        return out[0] if single else out

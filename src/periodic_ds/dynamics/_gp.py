"""The "original" dynamical system ``o(x)``: Gaussian-process regression.

scikit-learn fits the kernel hyperparameters by maximising the marginal
likelihood; prediction and the input Jacobian are then evaluated from the
cached weights ``α = (K + σ_n² I)⁻¹ y`` in closed form, batched (the
prediction is exactly scikit-learn's posterior mean).

The fit runs with BLAS limited to one thread: its matrices (at most
``max_points`` square) are too small for threads to pay off, and on a shared
machine BLAS threads slow each Cholesky factorisation down (the speed report,
``benchmarks/reports/speed``, times the fit).  The result is the same up to
rounding.
"""

from __future__ import annotations

import numpy as np
import torch

from .._runtime_numba import gp_batch

__all__ = ["GPVelocityField"]


def _single_thread_blas():
    """Context limiting BLAS/OpenMP libraries to one thread (no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        from contextlib import nullcontext

        return nullcontext()
    return threadpool_limits(1)


class GPVelocityField:
    """GP regression of velocity on position, with an RBF kernel.

    Parameters
    ----------
    max_points : int, default=400
        Largest training set; longer demonstrations are subsampled evenly in
        time (exact GP cost grows as ``n³``).
    n_restarts : int, default=0
        Extra optimiser restarts for the hyperparameters.
    random_state : int or None

    Attributes
    ----------
    X_ : ndarray (m, d)
        Training inputs.
    alpha_ : ndarray (m, k)
        Weights of the posterior mean.
    length_scale_, amplitude_, noise_ : float
        Fitted kernel ``amplitude² exp(−‖x − x'‖² / (2 length_scale²))`` plus
        white noise ``noise²``.
    y_mean_ : ndarray (k,)
        Prior mean of each output.

    Notes
    -----
    Away from the data the posterior mean returns to the prior mean
    ``y_mean_`` on the length scale ``length_scale_``.  For velocities the
    prior mean is zero (:meth:`fit` with ``center_y=False``), so ``o(x)``
    fades to zero far from the demonstration: there the correction ``u``
    supplies all the motion (towards ``V = c``), and on a level set that
    leaves the data ``o`` is small, which is why :class:`~periodic_ds.PeriodicDS`
    adds a tangential term by default.
    """

    def __init__(self, max_points: int = 400, n_restarts: int = 0, random_state=None):
        self.max_points = max_points
        self.n_restarts = n_restarts
        self.random_state = random_state

    def fit(self, X, Y, center_y=None):
        """Fit on inputs ``X (n, d)`` and outputs ``Y (n, k)``.

        Parameters
        ----------
        center_y : array-like of bool, shape (k,), optional
            Which outputs get their sample mean as prior mean (default none:
            prior mean zero for all outputs).
        """
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        X = np.asarray(X, float)
        Y = np.asarray(Y, float)
        if len(X) > self.max_points:
            idx = np.linspace(0, len(X) - 1, self.max_points).round().astype(int)
            X, Y = X[idx], Y[idx]
        center_y = np.zeros(Y.shape[1], bool) if center_y is None else np.asarray(center_y, bool)
        self.y_mean_ = np.where(center_y, Y.mean(0), 0.0)
        scale = np.sqrt(np.mean((Y - self.y_mean_) ** 2)) or 1.0
        ext = float(np.ptp(X, axis=0).max()) or 1.0
        kernel = ConstantKernel(1.0, (1e-2, 1e2)) * RBF(0.1 * ext, (1e-3 * ext, 10 * ext)) + WhiteKernel(
            1e-2, (1e-8, 1.0)
        )
        gp = GaussianProcessRegressor(kernel, normalize_y=False, n_restarts_optimizer=self.n_restarts,
                                      random_state=self.random_state)
        with _single_thread_blas():
            gp.fit(X, (Y - self.y_mean_) / scale)
        k = gp.kernel_
        self.X_ = np.ascontiguousarray(X)  # same layout as after loading: bitwise-equal predictions
        # back to the outputs' units: K scales by scale², so α = K⁻¹ y scales by 1 / scale
        self.alpha_ = np.ascontiguousarray(np.asarray(gp.alpha_).reshape(len(X), -1) / scale)
        self.amplitude_ = float(np.sqrt(k.k1.k1.constant_value)) * scale
        self.length_scale_ = float(k.k1.k2.length_scale)
        self.noise_ = float(np.sqrt(k.k2.noise_level)) * scale
        return self

    # -- state (for saving) ------------------------------------------------
    def get_state(self) -> dict:
        """Fitted arrays, by name (for :func:`periodic_ds.io.save`)."""
        return {
            "X": self.X_, "alpha": self.alpha_, "y_mean": self.y_mean_,
            "kernel": np.array([self.amplitude_, self.length_scale_, self.noise_]),
        }

    @classmethod
    def from_state(cls, state: dict, **params) -> GPVelocityField:
        self = cls(**params)
        self.X_ = np.ascontiguousarray(state["X"], float)
        self.alpha_ = np.ascontiguousarray(state["alpha"], float)
        self.y_mean_ = np.asarray(state["y_mean"], float)
        self.amplitude_, self.length_scale_, self.noise_ = map(float, state["kernel"])
        return self

    # -- prediction ----------------------------------------------------------
    def _compiled(self, x, want_jac):
        x = np.asarray(x, float)
        if x.ndim < 1 or x.shape[-1] != 2 or self.X_.shape[1] != 2:
            raise ValueError(f"the compiled GP mean takes 2-D inputs: x of shape {x.shape}, X_ of shape "
                             f"{self.X_.shape}")
        lead = x.shape[:-1]
        pts = np.ascontiguousarray(x.reshape(-1, 2))
        alpha = np.ascontiguousarray(np.asarray(self.alpha_, float).reshape(len(self.X_), -1))
        k = alpha.shape[1]
        mean = np.empty((len(pts), k))
        jac = np.empty((len(pts), k, 2) if want_jac else (0, k, 2))
        gp_batch(np.ascontiguousarray(self.X_, float), alpha, np.ascontiguousarray(self.y_mean_, float).reshape(k),
                 self.amplitude_**2, self.length_scale_**2, pts, mean, jac, want_jac)
        return mean.reshape(lead + (k,)), (jac.reshape(lead + (k, 2)) if want_jac else None)

    def predict(self, x) -> np.ndarray:
        """Posterior mean, ``x (..., 2) -> (..., k)`` (compiled kernel; :meth:`predict_torch` is the reference)."""
        return self._compiled(x, False)[0]

    def jacobian(self, x) -> np.ndarray:
        """Input Jacobian of the posterior mean, ``x (..., 2) -> (..., k, 2)`` (compiled kernel).

        ``∂m_j/∂x = Σ_i α_ij k(x, x_i) (x_i − x) / ℓ²``.
        """
        return self._compiled(x, True)[1]

    def predict_torch(self, x: torch.Tensor) -> torch.Tensor:
        """Posterior mean in torch (differentiable in ``x``), ``(..., d) -> (..., k)``."""
        X = torch.as_tensor(self.X_, dtype=x.dtype)
        a = torch.as_tensor(self.alpha_, dtype=x.dtype)
        d2 = ((x[..., None, :] - X) ** 2).sum(-1)
        kx = self.amplitude_**2 * torch.exp(-0.5 * d2 / self.length_scale_**2)
        return kx @ a + torch.as_tensor(self.y_mean_, dtype=x.dtype)

    def predict_and_jacobian_torch(self, x: torch.Tensor):
        """Posterior mean ``(..., k)`` and input Jacobian ``(..., k, d)`` in torch (as :meth:`jacobian`)."""
        X = torch.as_tensor(self.X_, dtype=x.dtype)
        a = torch.as_tensor(self.alpha_, dtype=x.dtype)
        diff = X - x[..., None, :]
        kx = self.amplitude_**2 * torch.exp(-0.5 * (diff**2).sum(-1) / self.length_scale_**2)
        mean = kx @ a + torch.as_tensor(self.y_mean_, dtype=x.dtype)
        return mean, torch.einsum("...m,mj,...md->...jd", kx, a, diff) / self.length_scale_**2

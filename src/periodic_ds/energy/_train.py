"""Training the energy: the loss of eqs. 4-7 and the shape terms we add."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from .._backend import DEFAULT_BACKEND, TORCH, check_backend
from ..geometry import outward_normals, ray_crossings, signed_area, winding_number
from ._fast import FlatEnergy, backward, forward
from ._fast_numba import loss_data, loss_side
from ._neum import NeumEnergy

__all__ = ["EnergyTrainingSet", "energy_loss", "train_energy"]


#: default cap on the demonstrated samples of the loss (every built-in data set has fewer than 1300)
MAX_POINTS = 2000


def _subsample(xs, vs, max_points):
    """Keep at most ``max_points`` samples in total, evenly in time within each demonstration."""
    total = sum(len(p) for p in xs)
    if max_points is None or total <= max_points:
        return xs, vs
    if max_points < 2 * len(xs):
        raise ValueError(f"max_points={max_points} leaves fewer than 2 samples per demonstration")
    out_x, out_v = [], []
    for p, v in zip(xs, vs):
        n = max(2, int(round(len(p) * max_points / total)))
        idx = np.linspace(0, len(p) - 1, min(n, len(p))).round().astype(int)
        out_x.append(p[idx])
        out_v.append(v[idx])
    return out_x, out_v


@dataclass
class EnergyTrainingSet:
    """Everything the loss needs, precomputed once (normalised units).

    Attributes
    ----------
    x : Tensor (N, 2)
        Demonstrated positions of all demonstrations, stacked.
    xdot : Tensor (N, 2)
        Demonstrated velocities.
    prev, curr : LongTensor (M,)
        Index pairs of consecutive samples *within* each demonstration
        (for ``J_t``; pairs never straddle two demonstrations).
    normals : Tensor (N, 2)
        Unit outward normals (zero where the velocity is zero).
    band, band_sign : Tensor (2K, 2), Tensor (2K,)
        Demonstrated points moved by ``band`` along the inward (sign −1) and
        outward (sign +1) normal.
    grid, grid_sign : Tensor (G, 2), Tensor (G,)
        Points of a ``grid_size²`` grid over a box 1.5x the demonstration's
        extent and of a coarser one over a box 3x the extent, farther than
        ``2 band`` from the demonstration, with sign −1 inside the
        demonstrated loop (winding number) and +1 outside.
    grid_radial : BoolTensor (G,)
        Grid points where ``V`` can increase along the ray from the centre
        without contradicting the loop: outside points whose outward ray
        never meets the loop again, and inside points that the initial centre
        sees without crossing the loop.
    orientation : float
        ``+1`` if the demonstration runs counter-clockwise, ``-1`` otherwise.
    """

    x: torch.Tensor
    xdot: torch.Tensor
    prev: torch.Tensor
    curr: torch.Tensor
    normals: torch.Tensor
    band: torch.Tensor
    band_sign: torch.Tensor
    grid: torch.Tensor
    grid_sign: torch.Tensor
    grid_radial: torch.Tensor
    orientation: float

    @classmethod
    def build(cls, positions, velocities, *, center=None, band=0.05, grid_size=64, dtype=torch.float64,
              max_points=MAX_POINTS):
        """Prepare the tensors from lists of ``(n_k, 2)`` arrays (normalised units).

        ``center`` (2,) is the initial centre, used for ``grid_radial``
        (default: the mean of the positions).  ``max_points`` caps the number
        of demonstrated samples of the loss (``None``: all): longer
        demonstrations are subsampled evenly in time, each in proportion to
        its length (the epoch cost grows linearly with the samples; a
        repeated loop adds little information).  The grid's distance test
        and inside/outside signs still use every sample.
        """
        xs_all = [np.asarray(p, float) for p in positions]
        vs_all = [np.asarray(v, float) for v in velocities]
        xs, vs = _subsample(xs_all, vs_all, max_points)
        x = np.concatenate(xs)
        xdot = np.concatenate(vs)
        offsets = np.cumsum([0] + [len(p) for p in xs])
        prev = np.concatenate([np.arange(o, o + len(p) - 1) for o, p in zip(offsets, xs)])
        area = sum(signed_area(p) for p in xs_all)
        orientation = 1.0 if area >= 0 else -1.0
        normals = outward_normals(xdot, orientation)
        ok = np.linalg.norm(normals, axis=1) > 0
        band_pts = np.concatenate([x[ok] - band * normals[ok], x[ok] + band * normals[ok]])
        band_sign = np.repeat([-1.0, 1.0], ok.sum())

        lo, hi = x.min(0), x.max(0)
        ext = hi - lo
        grids = []
        for margin, size in ((0.25, grid_size), (1.0, grid_size // 2)):
            axes = [np.linspace(lo[k] - margin * ext[k], hi[k] + margin * ext[k], size) for k in range(2)]
            grids.append(np.stack(np.meshgrid(*axes, indexing="xy"), axis=-1).reshape(-1, 2))
        grid = np.concatenate(grids)
        grid = grid[cKDTree(np.concatenate(xs_all)).query(grid)[0] > 2 * band]
        c0 = np.concatenate(xs_all).mean(0) if center is None else np.asarray(center, float)
        inside = np.zeros(len(grid), bool)
        radial = np.ones(len(grid), bool)
        for p in xs_all:  # a handful of demonstrations, each vectorised
            curve = p[:: max(1, len(p) // 400)]
            inside_p = np.abs(winding_number(grid, curve)) >= 0.5
            before, beyond = ray_crossings(c0, grid, curve)
            radial &= np.where(inside_p, before == 0, beyond == 0)
            inside |= inside_p
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
        return cls(
            x=t(x), xdot=t(xdot), prev=torch.as_tensor(prev), curr=torch.as_tensor(prev + 1),
            normals=t(normals), band=t(band_pts), band_sign=t(band_sign),
            grid=t(grid), grid_sign=t(np.where(inside, -1.0, 1.0)), grid_radial=torch.as_tensor(radial),
            orientation=orientation,
        )


def energy_loss(energy: NeumEnergy, data: EnergyTrainingSet, *, level=1.0, gamma=1.5, mu1=0.3,
                mu2=1e-3, mu3=1.0, margin=0.05, radial_step=0.05, use_trend=True, grid_index=None,
                band_index=None):
    """Total training loss and its terms.

    ``J = J_1 + μ1 (J_c + J_t) + μ2 J_θ + μ3 J_s``  (paper eq. 7, plus ``J_s``)

    * ``J_1 = mean tanh(γ cos²(∇V, ẋ))``  (eqs. 4-5)
    * ``J_c = mean (V(x_i) − c)²``  (eq. 6)
    * ``J_t = mean [(V_i − V_{i−1}) − (‖x_i − x_c‖ − ‖x_{i−1} − x_c‖)]²`` over
      consecutive samples of each demonstration (eq. 6; the paper writes
      ``‖x_i‖``: we measure from the current centre, the energy's origin).
    * ``J_θ``: sum of squared network weights.
    * ``J_s = J_n + J_band + J_grid`` (ours; ``mu3=0`` gives the paper's
      loss).  The paper's terms are blind to *which side* of the
      demonstration is inside (``cos²`` ignores the sign of ``∇V·n``), so the
      ``V = c`` set may fold back, leave the demonstration, or gain extra
      components, and ``V`` may have ridges just beside the loop where
      trajectories get trapped.  ``J_n = mean relu(−cos(∇V, n))`` asks the
      gradient to point outward across the loop; ``J_band`` and ``J_grid``
      are squared hinges ``relu(s (c − V) + m c)²`` asking ``V < c (1 − m)``
      on points inside the loop (``s = −1``) and ``V > c (1 + m)`` outside
      (``s = +1``): just beside it, and on a grid around it.  ``J_radial``
      asks ``V`` not to decrease over a step ``radial_step`` towards the
      centre on grid points where a radial increase is consistent with the
      loop (``grid_radial``): this rules out spurious minima outside the
      loop and maxima inside it there.

    Parameters
    ----------
    grid_index, band_index : LongTensor, optional
        Subsets of the grid and band points to use (all by default).

    Returns
    -------
    loss : Tensor ()
    terms : dict of str to float
    """
    x = data.x
    v, g = energy.energy_and_gradient(x, create_graph=True)
    eps = torch.finfo(x.dtype).eps
    gn = g.norm(dim=-1)
    cos = (g * data.xdot).sum(-1) / (gn * data.xdot.norm(dim=-1) + eps)
    j1 = torch.tanh(gamma * cos * cos).mean()
    jc = ((v - level) ** 2).mean()
    if use_trend:
        r = (x - energy.center).norm(dim=-1)
        jt = (((v[data.curr] - v[data.prev]) - (r[data.curr] - r[data.prev])) ** 2).mean()
    else:
        jt = torch.zeros_like(jc)
    jw = energy.weight_penalty()
    loss = j1 + mu1 * (jc + jt) + mu2 * jw
    terms = {"J1": j1, "Jc": jc, "Jt": jt, "Jtheta": jw}
    if mu3 > 0:
        cos_n = (g * data.normals).sum(-1) / (gn + eps)
        jn = torch.relu(-cos_n).mean()
        gi = slice(None) if grid_index is None else grid_index
        grid, gsign, radial = data.grid[gi], data.grid_sign[gi], data.grid_radial[gi]
        band, bsign = (data.band, data.band_sign) if band_index is None else (
            data.band[band_index], data.band_sign[band_index])
        # points a step back towards the centre, for the radial-increase term
        out = grid[radial] - energy.center.detach()
        back = grid[radial] - radial_step * out / out.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        nb, ng = len(band), len(grid)
        vs = energy(torch.cat([band, grid, back]))  # one pass for all side points
        hinge = torch.relu(torch.cat([bsign, gsign]) * (level - vs[: nb + ng]) + margin * level) ** 2
        zero = vs.sum() * 0
        jb = hinge[:nb].mean() if nb else zero
        jg = hinge[nb:].mean() if ng else zero
        # V must not decrease towards the outside where that is consistent with the loop
        jr = (torch.relu(vs[nb + ng:] - vs[nb:nb + ng][radial]) ** 2).mean() if len(back) else zero
        js = jn + jb + jg + jr
        loss = loss + mu3 * js
        terms.update(Jn=jn, Jband=jb, Jgrid=jg, Jradial=jr, Js=js)
    terms["J"] = loss
    return loss, {k: float(t.detach()) for k, t in terms.items()}


def _numpy_data(data: EnergyTrainingSet, dtype):
    """The training set as NumPy arrays (once per training)."""
    n = lambda t: np.ascontiguousarray(t.detach().cpu().numpy(), dtype)  # noqa: E731
    xdot = n(data.xdot)
    return dict(
        x=n(data.x), xdot=xdot, xdot_norm=np.sqrt(xdot[:, 0] ** 2 + xdot[:, 1] ** 2),
        normals=n(data.normals), prev=data.prev.cpu().numpy(), curr=data.curr.cpu().numpy(),
        band=n(data.band), band_sign=n(data.band_sign), grid=n(data.grid), grid_sign=n(data.grid_sign),
        grid_radial=data.grid_radial.cpu().numpy().astype(bool),
    )


def _compiled_loss(fe, D, *, level=1.0, gamma=1.5, mu1=0.3, mu2=1e-3, mu3=1.0, margin=0.05, radial_step=0.05,
                   use_trend=True, grid_index=None, band_index=None, grad=None):
    """:func:`energy_loss` and its parameter gradient in the compiled tier (:mod:`._fast`, no autograd).

    Same terms as :func:`energy_loss`, evaluated on the same points; returns the
    loss (a float) and fills ``grad`` (flat, layout of ``fe``) when given.
    """
    dt = fe.dtype
    eps = float(np.finfo(dt).eps)
    x = D["x"]
    nd = len(x)
    center = fe.views["center"]
    pts = [x]
    if mu3 > 0:
        gi = slice(None) if grid_index is None else grid_index
        bi = slice(None) if band_index is None else band_index
        grid, gsign, radial = D["grid"][gi], D["grid_sign"][gi], D["grid_radial"][gi]
        band, bsign = D["band"][bi], D["band_sign"][bi]
        gr = grid[radial]
        out = gr - center
        on = np.sqrt(out[:, 0] ** 2 + out[:, 1] ** 2)
        back = gr - radial_step * out / np.maximum(on, 1e-12)[:, None]
        nb, ng = len(band), len(grid)
        pts += [band, grid, back]
    X = np.concatenate(pts) if len(pts) > 1 else x
    V, g, cache = forward(fe, X, nd)
    v = V[:nd]
    want = grad is not None
    Vbar = np.empty(len(X), dt)
    gbar = np.empty((nd, 2), dt)
    c_b = np.zeros(2, dt)
    j1, jc, jt, jn = loss_data(v, g, D["xdot"], D["xdot_norm"], D["normals"], x, center, D["prev"], D["curr"],
                               float(gamma), float(mu1), float(mu3), float(level), eps, bool(use_trend), want,
                               Vbar, gbar, c_b)
    wflat = fe.flat * fe.weight_mask
    jw = float(np.dot(wflat, fe.flat))
    loss = j1 + mu1 * (jc + jt) + mu2 * jw
    if mu3 > 0:
        jb, jg, jr = loss_side(V, nd, nb, ng, bsign, gsign, np.flatnonzero(radial), float(level),
                               float(margin), float(mu3), want, Vbar)
        loss += mu3 * (jn + jb + jg + jr)
    if want:
        backward(fe, cache, Vbar, gbar, out=grad)
        grad += (2.0 * mu2) * wflat
        fe.view(grad)["center"][...] += c_b
    return float(loss)


def _adam_step(flat, grad, m, v, step, lr, mask, beta1=0.9, beta2=0.999, eps=1e-8):
    """One step of torch's Adam (single-tensor form, same formulas) on a flat vector."""
    if mask is not None:
        grad = np.where(mask, grad, 0)
    m += (1.0 - beta1) * (grad - m)  # exp_avg.lerp_(grad, 1 - beta1)
    v *= beta2
    v += (1.0 - beta2) * grad * grad
    bc1 = 1.0 - beta1**step
    bc2 = 1.0 - beta2**step
    denom = np.sqrt(v) / (bc2**0.5) + eps
    upd = m / denom * (lr / bc1)
    if mask is not None:
        upd = np.where(mask, upd, 0)
    flat -= upd


def train_energy(energy: NeumEnergy, data: EnergyTrainingSet, *, epochs=2000, lr=0.01, progress=False,
                 desc="learning V", grid_batch=512, band_batch=512, backend=DEFAULT_BACKEND, **loss_kw):
    """Full-batch Adam on :func:`energy_loss`; returns the final terms.

    Parameters
    ----------
    energy : NeumEnergy
        Trained in place.
    data : EnergyTrainingSet
    epochs : int
    lr : float
    progress : bool
        Show a tqdm progress bar with the current loss.
    grid_batch, band_batch : int
        Grid and band points of ``J_grid`` and ``J_band`` drawn afresh (from
        torch's global generator) each epoch; the final terms use all.
    backend : {"compiled", "torch"}
        "compiled" (default) evaluates the same loss and its exact gradient
        with the hand-written forward/backward of :mod:`._fast` (BLAS products
        and numba kernels) and runs Adam on a flat vector; "torch" is the
        reference: autograd's double backward through :func:`energy_loss` and
        ``torch.optim.Adam``.  Both draw the same subsets from torch's global
        generator and agree up to floating-point rounding.
    **loss_kw
        Passed to :func:`energy_loss`.

    Returns
    -------
    dict
        The loss terms after the last step (``history`` holds ``J`` per epoch).
    """
    check_backend(backend)
    history = np.empty(epochs)
    bar = tqdm(range(epochs), desc=desc, disable=not progress, leave=False)
    if backend == TORCH:
        opt = torch.optim.Adam(energy.parameters(), lr=lr)
        for i in bar:
            opt.zero_grad(set_to_none=True)
            gi = torch.randperm(len(data.grid))[:grid_batch] if len(data.grid) > grid_batch else None
            bi = torch.randperm(len(data.band))[:band_batch] if len(data.band) > band_batch else None
            loss, _ = energy_loss(energy, data, grid_index=gi, band_index=bi, **loss_kw)
            loss.backward()
            opt.step()
            history[i] = float(loss.detach())
            if progress and i % 50 == 0:
                bar.set_postfix(loss=f"{history[i]:.4f}")
    else:
        fe = FlatEnergy.from_module(energy)
        mask = fe.trainable_mask(energy)
        mask = None if mask.all() else mask
        D = _numpy_data(data, fe.dtype)
        grad = np.zeros(fe.size, fe.dtype)
        m = np.zeros(fe.size, fe.dtype)
        v = np.zeros(fe.size, fe.dtype)
        n_grid, n_band = len(data.grid), len(data.band)
        # the matrices are tiny: BLAS threads only add synchronisation (and compete on a shared machine)
        with threadpool_limits(1, user_api="blas"):
            for i in bar:
                gi = torch.randperm(n_grid)[:grid_batch].numpy() if n_grid > grid_batch else None
                bi = torch.randperm(n_band)[:band_batch].numpy() if n_band > band_batch else None
                history[i] = _compiled_loss(fe, D, grid_index=gi, band_index=bi, grad=grad, **loss_kw)
                _adam_step(fe.flat, grad, m, v, i + 1, lr, mask)
                if progress and i % 50 == 0:
                    bar.set_postfix(loss=f"{history[i]:.4f}")
        fe.to_module(energy)
    _, terms = energy_loss(energy, data, **loss_kw)
    terms["history"] = history
    return terms

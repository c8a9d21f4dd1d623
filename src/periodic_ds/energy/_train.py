"""Training the energy: the loss of eqs. 4-7 and the shape terms we add."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..geometry import outward_normals, ray_crossings, signed_area, winding_number
from ._neum import NeumEnergy

__all__ = ["EnergyTrainingSet", "energy_loss", "train_energy"]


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
    def build(cls, positions, velocities, *, center=None, band=0.05, grid_size=64, dtype=torch.float64):
        """Prepare the tensors from lists of ``(n_k, 2)`` arrays (normalised units).

        ``center`` (2,) is the initial centre, used for ``grid_radial``
        (default: the mean of the positions).
        """
        xs = [np.asarray(p, float) for p in positions]
        vs = [np.asarray(v, float) for v in velocities]
        x = np.concatenate(xs)
        xdot = np.concatenate(vs)
        offsets = np.cumsum([0] + [len(p) for p in xs])
        prev = np.concatenate([np.arange(o, o + len(p) - 1) for o, p in zip(offsets, xs)])
        area = sum(signed_area(p) for p in xs)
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
        grid = grid[cKDTree(x).query(grid)[0] > 2 * band]
        c0 = x.mean(0) if center is None else np.asarray(center, float)
        inside = np.zeros(len(grid), bool)
        radial = np.ones(len(grid), bool)
        for p in xs:  # a handful of demonstrations, each vectorised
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


def train_energy(energy: NeumEnergy, data: EnergyTrainingSet, *, epochs=2000, lr=0.01, progress=False,
                 desc="learning V", grid_batch=512, band_batch=512, **loss_kw):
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
    **loss_kw
        Passed to :func:`energy_loss`.

    Returns
    -------
    dict
        The loss terms after the last step (``history`` holds ``J`` per epoch).
    """
    from tqdm.auto import tqdm

    opt = torch.optim.Adam(energy.parameters(), lr=lr)
    history = np.empty(epochs)
    bar = tqdm(range(epochs), desc=desc, disable=not progress, leave=False)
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
    _, terms = energy_loss(energy, data, **loss_kw)
    terms["history"] = history
    return terms


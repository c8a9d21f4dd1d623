"""A certified energy: a radial energy behind a learned diffeomorphism (an extension beyond the paper).

    V(x) = ‖Φ(x) − Φ(x_c)‖²,    Φ = C_L ∘ R_L ∘ … ∘ C_1 ∘ R_1

Each ``R_k`` is a rotation by a learned angle ``a_k`` and each ``C_k`` an
affine coupling of the plane: with ``d = k mod 2`` the coordinate ``u = y_d``
passes through and the other becomes ``v e^{s_k(u)} + t_k(u)``.  The two
functions of one variable ``s_k`` and ``t_k`` are uniform cubic B-splines
(P-splines: many knots and a penalty on the coefficients' second
differences, :meth:`FlowEnergy.roughness`) on ``K`` intervals of
``[−B, B]`` (:data:`BOUND`, normalised units), constant outside it; the
coefficients of ``s`` are ``S tanh(·)`` of free parameters, so
``|s| ≤ S`` = :data:`MAX_LOG_SCALE` everywhere (a B-spline is a convex
combination of its coefficients).  Every layer is a smooth (C²) bijection of
the plane whose Jacobian has determinant ``e^{s} > 0``, so ``Φ`` is a
diffeomorphism and ``∇V(x) = 2 J_Φ(x)ᵀ (Φ(x) − Φ(x_c))`` vanishes only at
``x_c``: no spurious critical point anywhere, by construction.  The level
set ``V = c`` is the image under ``Φ⁻¹`` (closed form) of a circle, one
simple closed curve around ``x_c``.  Beyond the spline range each layer is
affine with ``|s| ≤ S``, so ``V`` is radially unbounded.

A spline evaluation costs the same few operations whatever ``K`` (one cell
and its four coefficients), which makes the flow as cheap to train and to
evaluate as the paper's energy (docs/design.md, section 2.17).

Parameters, in one flat vector (:func:`flow_layout`): ``center (2)``,
``angles (L)``, ``scale (L, K + 1)`` (before ``S tanh``), ``shift (L, K + 1)``.
The kernels receive the evaluated form (:meth:`FlowEnergy.kernel_arrays`):
``center``, ``cos a (L)``, ``sin a (L)``, then per layer the coefficients of
``s`` and of ``t``, each padded by three copies of its end value on both
sides (``K + 7``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

__all__ = ["FlowEnergy", "flow_layout", "kernel_arrays", "spline_cells", "curve_loss", "MAX_LOG_SCALE", "BOUND", "PAD"]

#: bound on each coupling's log-scale ``|s|`` (a layer stretches by at most ``e^S``)
MAX_LOG_SCALE = 2.0
#: the splines vary on ``[−BOUND, BOUND]`` (normalised units: the data's RMS radius is 1) and are constant outside
BOUND = 3.0
#: copies of the end coefficient on each side of a padded coefficient row
PAD = 3


def flow_layout(knots: int, n_layers: int) -> int:
    """Length of the flat parameter vector of a flow of ``n_layers`` couplings with ``knots`` spline intervals."""
    return 2 + int(n_layers) * (1 + 2 * (int(knots) + 1))


def spline_cells(u: torch.Tensor, knots: int, bound: float = BOUND):
    """Where ``u (...)`` falls on the uniform cubic B-spline grid of ``knots`` intervals over ``[−bound, bound]``.

    Returns ``index (..., 4)`` into a padded coefficient row (:data:`PAD`
    copies of each end value), the basis weights ``w (..., 4)`` (a partition
    of unity) and their derivatives in ``u`` ``dw (..., 4)``: a spline with
    coefficients ``c`` is ``(w · c[index]).sum(-1)`` and its derivative
    ``(dw · c[index]).sum(-1)``.  Outside ``[−bound − h, bound + h]``
    (``h = 2 bound / knots``) every weight sits on the end coefficient and
    ``dw = 0``: the spline is constant there, and C² everywhere.
    """
    k = int(knots)
    inv_h = k / (2.0 * bound)
    tau = (u + bound) * inv_h
    inside = (tau > -1.0) & (tau < k + 1.0)
    tau = tau.clamp(-1.0, k + 1.0)
    cell = torch.floor(tau).clamp(max=k)
    f = tau - cell
    g = 1.0 - f
    f2 = f * f
    w = torch.stack([g * g * g / 6, (3 * f2 * f - 6 * f2 + 4) / 6, (-3 * f2 * f + 3 * f2 + 3 * f + 1) / 6,
                     f2 * f / 6], -1)
    dw = torch.stack([-0.5 * g * g, 1.5 * f2 - 2 * f, -1.5 * f2 + f + 0.5, 0.5 * f2], -1)
    dw = dw * (inv_h * inside.to(u.dtype))[..., None]
    index = (cell.long() + (PAD - 1))[..., None] + torch.arange(4, device=u.device)
    return index, w, dw


class FlowEnergy(nn.Module):
    """``V(x) = ‖Φ(x) − Φ(x_c)‖²`` with ``Φ`` a learned diffeomorphism of the plane (module docstring).

    Parameters
    ----------
    knots : int
        Intervals ``K`` of each coupling's splines over ``[−bound, bound]``.
    n_layers : int
        Number ``L`` of rotation + coupling layers.
    center : array-like (2,), optional
        Initial centre ``x_c``.
    bound : float
        Half-width ``B`` of the splines' range (normalised units).

    Notes
    -----
    Batched over leading axes, ``x (..., 2)``; follows the dtype of its
    parameters.  Same interface as :class:`~periodic_ds.energy.NeumEnergy`:
    ``forward``, ``energy_and_gradient``, ``center``.  Every coupling starts
    as the identity (all coefficients zero).
    """

    kind = "flow"

    def __init__(self, knots: int = 48, n_layers: int = 8, center=None, bound: float = BOUND):
        super().__init__()
        if int(knots) < 1 or int(n_layers) < 1 or not float(bound) > 0:
            raise ValueError(f"knots and n_layers must be positive integers and bound positive, got {knots}, "
                             f"{n_layers} and {bound}")
        self.knots = int(knots)
        self.n_layers = int(n_layers)
        self.bound = float(bound)
        c0 = torch.zeros(2) if center is None else torch.as_tensor(center, dtype=torch.float32)
        self.center = nn.Parameter(c0.clone().reshape(2))
        self.angles = nn.Parameter(torch.zeros(self.n_layers))
        self.scale = nn.Parameter(torch.zeros(self.n_layers, self.knots + 1))
        self.shift = nn.Parameter(torch.zeros(self.n_layers, self.knots + 1))

    @property
    def width(self) -> int:
        """The spline intervals ``K`` (the model file's ``width``)."""
        return self.knots

    def coefficients(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The padded spline coefficients of ``s`` (``S tanh`` applied) and of ``t``, each ``(L, K + 1 + 2 PAD)``."""
        s = MAX_LOG_SCALE * torch.tanh(self.scale)
        pad = lambda c: torch.cat([c[:, :1].expand(-1, PAD), c, c[:, -1:].expand(-1, PAD)], 1)  # noqa: E731
        return pad(s), pad(self.shift)

    def _layer(self, k, u, coefs, derivative=False):
        s_pad, t_pad = coefs
        index, w, dw = spline_cells(u, self.knots, self.bound)
        cs, ct = s_pad[k][index], t_pad[k][index]
        out = ((w * cs).sum(-1), (w * ct).sum(-1))
        return out + ((dw * cs).sum(-1), (dw * ct).sum(-1)) if derivative else out

    def transform(self, x: torch.Tensor) -> torch.Tensor:
        """``Φ(x)``, ``(..., 2) -> (..., 2)``."""
        coefs = self.coefficients()
        a, b = x[..., 0], x[..., 1]
        for k in range(self.n_layers):
            c, s = torch.cos(self.angles[k]), torch.sin(self.angles[k])
            a, b = c * a - s * b, s * a + c * b
            if k % 2 == 0:
                ls, t = self._layer(k, a, coefs)
                b = b * torch.exp(ls) + t
            else:
                ls, t = self._layer(k, b, coefs)
                a = a * torch.exp(ls) + t
        return torch.stack([a, b], -1)

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """``Φ⁻¹(z)``, ``(..., 2) -> (..., 2)``, in closed form: the layers undone in reverse order.

        A coupling keeps ``u``, so ``v = (v' − t(u)) e^{−s(u)}``; a rotation
        is undone by its transpose.  ``Φ(Φ⁻¹(z)) = z`` to rounding.
        """
        coefs = self.coefficients()
        a, b = z[..., 0], z[..., 1]
        for k in reversed(range(self.n_layers)):
            if k % 2 == 0:
                ls, t = self._layer(k, a, coefs)
                b = (b - t) * torch.exp(-ls)
            else:
                ls, t = self._layer(k, b, coefs)
                a = (a - t) * torch.exp(-ls)
            c, s = torch.cos(self.angles[k]), torch.sin(self.angles[k])
            a, b = c * a + s * b, -s * a + c * b
        return torch.stack([a, b], -1)

    def transform_and_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``Φ(x) (..., 2)`` and its Jacobian ``J_Φ(x) (..., 2, 2)`` (rows: components), by forward-mode tangents.

        Per layer: a rotation maps the rows by ``R``; a coupling keeps the
        row of ``u`` and maps that of ``v`` to ``e^{s} J_v + (v e^{s} s'(u) + t'(u)) J_u``.
        """
        coefs = self.coefficients()
        a, b = x[..., 0], x[..., 1]
        one, zero = torch.ones_like(a), torch.zeros_like(a)
        ja, jb = torch.stack([one, zero], -1), torch.stack([zero, one], -1)  # gradient rows of a and b, (..., 2)
        for k in range(self.n_layers):
            c, s = torch.cos(self.angles[k]), torch.sin(self.angles[k])
            a, b = c * a - s * b, s * a + c * b
            ja, jb = c * ja - s * jb, s * ja + c * jb
            u, v, ju, jv = (a, b, ja, jb) if k % 2 == 0 else (b, a, jb, ja)
            ls, t, dls, dt = self._layer(k, u, coefs, derivative=True)
            e = torch.exp(ls)
            jv = e[..., None] * jv + (v * e * dls + dt)[..., None] * ju
            v = v * e + t
            a, b, ja, jb = (u, v, ju, jv) if k % 2 == 0 else (v, u, jv, ju)
        return torch.stack([a, b], -1), torch.stack([ja, jb], -2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Energy ``V(x)``, ``(..., 2) -> (...)``."""
        z = self.transform(x) - self.transform(self.center[None])[0]
        return (z * z).sum(-1)

    def energy_and_gradient(self, x: torch.Tensor, create_graph: bool = False):
        """``V (...)`` and ``∇V = 2 J_Φᵀ (Φ(x) − Φ(x_c))`` ``(..., 2)`` at ``x (..., 2)``.

        In closed form through :meth:`transform_and_jacobian` (the tests
        compare it with autograd's gradient of :meth:`forward`).
        ``create_graph=False`` detaches the result.
        """
        with torch.set_grad_enabled(create_graph or torch.is_grad_enabled()):
            y, jac = self.transform_and_jacobian(x)
            z = y - self.transform(self.center[None])[0]
            v = (z * z).sum(-1)
            g = 2.0 * (jac * z[..., :, None]).sum(-2)
        return (v, g) if create_graph else (v.detach(), g.detach())

    def roughness(self) -> torch.Tensor:
        """``Σ_k ∫ s_k''² + t_k''² du`` of the splines, as the P-spline sum ``Σ (Δ² c)² / h³``.

        The second differences run over each coefficient row padded by one
        copy of its end value on each side (so a slope at the ends of the
        range costs too); ``h = 2B/K`` is the knot spacing.
        """
        h = 2.0 * self.bound / self.knots
        s_pad, t_pad = self.coefficients()
        total = self.center.new_zeros(())
        for c in (s_pad[:, PAD - 1:-(PAD - 1)], t_pad[:, PAD - 1:-(PAD - 1)]):
            d2 = c[:, 2:] - 2.0 * c[:, 1:-1] + c[:, :-2]
            total = total + (d2 * d2).sum()
        return total / h**3

    def flat(self) -> np.ndarray:
        """The parameters as one float64 vector (:func:`flow_layout`: centre, angles, scale, shift)."""
        parts = [self.center, self.angles, self.scale, self.shift]
        out = torch.cat([p.detach().double().reshape(-1) for p in parts]).numpy().copy()
        assert len(out) == flow_layout(self.knots, self.n_layers)
        return out

    def load_flat(self, flat) -> FlowEnergy:
        """Set the parameters from a vector of :meth:`flat`'s layout (in place, keeping the dtype); returns self."""
        flat = np.asarray(flat, float).reshape(-1)
        if len(flat) != flow_layout(self.knots, self.n_layers):
            raise ValueError(f"expected {flow_layout(self.knots, self.n_layers)} parameters, got {len(flat)}")
        o = 0
        with torch.no_grad():
            for p in (self.center, self.angles, self.scale, self.shift):
                n = p.numel()
                p.copy_(torch.as_tensor(flat[o:o + n].reshape(p.shape), dtype=p.dtype))
                o += n
        return self

    def kernel_arrays(self) -> np.ndarray:
        """The flow in the compiled kernels' form, float64 (module docstring): centre, cos, sin, padded s and t."""
        return kernel_arrays(self.flat(), self.knots, self.n_layers)


def kernel_arrays(flat, knots: int, n_layers: int) -> np.ndarray:
    """The kernels' form (module docstring) of a flat parameter vector of :func:`flow_layout`, float64."""
    flat = np.asarray(flat, np.float64)
    k1, nl = int(knots) + 1, int(n_layers)
    angles = flat[2:2 + nl]
    s = MAX_LOG_SCALE * np.tanh(flat[2 + nl:2 + nl + nl * k1].reshape(nl, k1))
    t = flat[2 + nl + nl * k1:].reshape(nl, k1)
    rows = np.stack([np.pad(s, ((0, 0), (PAD, PAD)), mode="edge"), np.pad(t, ((0, 0), (PAD, PAD)), mode="edge")], 1)
    return np.concatenate([flat[:2], np.cos(angles), np.sin(angles), rows.reshape(-1)])


def curve_loss(energy: FlowEnergy, x: torch.Tensor, phases: torch.Tensor, offset, *, level=1.0, spread=1.0,
               n_curve=256, smoothing=0.0, shape_points=None, shape_target=None, shape_weight=0.0):
    """The flow's training objective: the demonstration as the image of a circle (eq. 6's ``V = c``).

    With ``C(φ) = Φ⁻¹(Φ(x_c) + √c (cos φ, sin φ))``, the curve ``V = c``:

        J = mean_i ‖C(θ_i + δ) − x_i‖²  +  spread · mean_k min_i ‖C(φ_k) − x_i‖²  +  smoothing · roughness
            + shape_weight · mean_j (‖Φ(p_j) − Φ(x_c)‖ − √c (1 + α s_j))²

    over the demonstrated positions ``x (N, 2)`` at their phases ``θ (N,)``
    (rad, increasing counter-clockwise), with ``δ`` a learned phase offset
    (a 0-d tensor) and ``φ_k`` ``n_curve`` even angles.  The first term
    puts every sample on the curve at its phase; the second keeps every part
    of the curve near a sample, so that the curve cannot leave the
    demonstration between samples; the third is
    :meth:`FlowEnergy.roughness`, which keeps the splines smooth where no
    sample constrains them; the fourth asks the radius ``√V`` at the points
    ``shape_points (K, 2)`` to grow linearly with their signed distances
    ``shape_target (K,)`` to the demonstration (:func:`shape_targets`), at
    the slope ``α`` that fits best, so that the level sets off the loop
    follow its offset curves and ``−∇V`` leads to the nearest part of the
    loop (docs/design.md, section 2.17).  The first two are in the demonstration's
    (normalised) units, so a sample off the level set costs its distance
    however steep ``V`` is there, and since ``Φ⁻¹`` maps the disc onto the
    inside of the curve no grid of inside and outside points is needed.
    Both sets of angles go through ``Φ⁻¹`` in one pass.  Returns
    ``(J, terms)`` with ``terms`` ``J``, ``curve_rmse``, ``spread_rmse``
    (the square roots of the two means), ``roughness`` and ``shape_rmse``.
    """
    z0 = energy.transform(energy.center[None])[0]
    r = math.sqrt(level)
    n = x.shape[0]
    angle = phases + offset
    if spread > 0:
        phi = torch.arange(int(n_curve), dtype=x.dtype) * (2 * math.pi / int(n_curve))
        angle = torch.cat([angle, phi])
    pts = energy.inverse(z0 + r * torch.stack([torch.cos(angle), torch.sin(angle)], -1))
    on = ((pts[:n] - x) ** 2).sum(-1).mean()
    loss = on
    terms = {"curve_rmse": math.sqrt(max(float(on.detach()), 0.0))}
    if spread > 0:
        near = torch.cdist(pts[n:], x).min(-1).values.pow(2).mean()
        loss = loss + spread * near
        terms["spread_rmse"] = math.sqrt(max(float(near.detach()), 0.0))
    if smoothing > 0:
        rough = energy.roughness()
        loss = loss + smoothing * rough
        terms["roughness"] = float(rough.detach())
    if shape_weight > 0 and shape_points is not None and len(shape_points):
        rho = (energy.transform(shape_points) - z0).norm(dim=-1)
        s = shape_target
        slope = ((s * (rho / r - 1.0)).sum() / (s * s).sum()).detach()  # the best slope (envelope theorem)
        shape = ((rho - r * (1.0 + slope * s)) ** 2).mean()
        loss = loss + shape_weight * shape
        terms["shape_rmse"] = math.sqrt(max(float(shape.detach()), 0.0))
    terms["J"] = float(loss.detach())
    return loss, terms

"""The torch reference of a :class:`periodic_ds.system.PeriodicSystem`'s law (autograd for ``∇V``).

The compiled kernel (:mod:`periodic_ds.runtime`) is tested against these two
functions; they take the system's parts and constants and import nothing of
the system module.
"""

from __future__ import annotations

import torch

from .dynamics import loop_speed_torch, project_velocity, sync_speed_torch, tangent_directions, tangential_floor

__all__ = ["plane_field", "frame_field"]


def plane_field(system, xn: torch.Tensor, create_graph: bool = False, reference=None):
    """The planar law in torch: corrected velocity ``(..., 2)`` and feasibility ``(...)`` at ``p_n (..., 2)``.

    Normalised units.  Eq. 11's target ``b = −(d/c) V + d``, the tangential
    law of ``tangential`` (docs/design.md), the closed-form correction of
    eqs. 12–15, and a guard far from the centre (``‖p_n − x_c‖ > 1e3``, or a
    non-finite result) that heads back at full speed.  ``reference``: the
    reference's phase (rad) and rate (rad/s), two tensors broadcast against
    ``xn[..., 0]``: the synchronised speed along the level set
    (:func:`periodic_ds.dynamics.sync_speed_torch`, phase law only).
    """
    energy = system.energy_model
    v, g = energy.energy_and_gradient(xn, create_graph=create_graph)
    pred = system.gp.predict_torch(xn)
    o = pred[..., :2]
    vmax = system.max_speed / system.scale
    if system.tangential in ("floor", "speed"):
        tan = tangent_directions(g, system.orientation)
        speed = torch.clamp(pred[..., 2], min=0.0, max=vmax)
        o = tangential_floor(o, tan, system.speed_gain * speed, exact=system.tangential == "speed")
    elif system.tangential == "phase":
        tan = tangent_directions(g, system.orientation)
        nodes = torch.tensor(system.phase_loop, dtype=xn.dtype)
        speeds = torch.tensor(system.phase_speed, dtype=xn.dtype)
        band2 = system.tangent_band_normalised ** 2
        if reference is None:
            speed = loop_speed_torch(nodes, speeds, xn, band2)
        else:  # this law runs at tempo 1 and is scaled below: the reference's rate by 1/tempo
            clock = torch.tensor(system.loop_clock.kernel_array(), dtype=xn.dtype)
            phase, rate = (torch.as_tensor(r, dtype=xn.dtype) for r in reference)
            speed = sync_speed_torch(nodes, clock, xn, phase, rate / system.tempo,
                                     system.sync_gain * system.loop_clock.omega, band2)
        o = tangential_floor(o, tan, torch.clamp(speed, min=0.0, max=vmax), exact=True)
    elif reference is not None:
        raise ValueError(f'synchronised replay needs the phase law (tangential="phase"), this system has '
                         f'{system.tangential!r}')
    b = -(system.rate / system.level) * v + system.rate
    w, feasible = project_velocity(o, g, b, vmax)
    # the direction home is x̄ / max|x̄ᵢ|, so that it survives ‖x̄‖² overflowing
    xbar = torch.clamp(torch.nan_to_num(xn - energy.center), -1e300, 1e300)
    amax = xbar.abs().amax(dim=-1, keepdim=True)
    unit = xbar / torch.where(amax > 0, amax, torch.ones_like(amax))
    un = unit.norm(dim=-1, keepdim=True)
    far = (amax * un > 1e3) | ~torch.isfinite(w).all(-1, keepdim=True)
    home = -vmax * unit / torch.where(un > 0, un, torch.ones_like(un))
    w = torch.where(far, home, w)
    return system.tempo * w, feasible & ~far[..., 0]


def frame_field(system, y: torch.Tensor, create_graph: bool = False, reference=None):
    """Velocity in frame coordinates ``(..., D)`` (user units) at ``y (..., D)``: eq. 16 on the planar law.

    Where ``‖(ṗ, ż)‖`` exceeds :attr:`speed_limit` the whole velocity is scaled by one factor;
    ``reference`` as in :func:`plane_field`.
    """
    off = torch.tensor(system.offset, dtype=y.dtype)
    xn = (y[..., :2] - off) / system.scale
    w, ok = plane_field(system, xn, create_graph=create_graph, reference=reference)
    pdot = w * system.scale
    if system.tracker is None:
        return pdot, ok
    f, jac = system.tracker.predict_and_jacobian_torch(xn)
    zdot = -system.tempo * system.track_gain * (y[..., 2:] - f) + (jac @ w[..., None])[..., 0]
    zdot = torch.clamp(torch.nan_to_num(zdot), -1e150, 1e150)  # any overflow is scaled away below
    v = torch.cat([pdot, zdot], dim=-1)
    n = v.norm(dim=-1, keepdim=True)
    v = v * torch.clamp(system.speed_limit / torch.where(n > 0, n, torch.ones_like(n)), max=1.0)
    return v, ok

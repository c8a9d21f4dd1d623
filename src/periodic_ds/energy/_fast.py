"""Hand-written forward, gradient and loss backward of :class:`NeumEnergy` (NumPy).

Why this exists
---------------
Training ``V`` differentiates a loss that contains ``∇V``; with autograd that
is a double backward through four small networks, several thousand tiny torch
operations per epoch (about 15 ms on a 2-core CPU, where torch's ``tanh`` and
small matrix products are also several times slower than NumPy's).  This
module evaluates exactly the same function with few, larger NumPy operations:

* ``∇V`` in closed form.  With ``y = R(θ(x̄)) x̄`` in polar form ``(r, φ)``,
  ``V = λ(r, φ)² r²`` and ``λ = Λ(r, φ) + η r²`` with
  ``Λ = Σ_k ω_k(φ)[tanh(α_k(φ) r + β_k(φ)) − tanh β_k(φ)]``, so only the
  *angular* derivative of the three direction networks is needed (one
  forward-mode tangent along ``ŷ⊥``), plus the two input derivatives of the
  rotation network ``θ`` (two forward-mode tangents).
* The three direction networks (NN1-3) are evaluated as one batched matrix
  product (their weights stacked along a leading axis of 3).
* All points of one loss evaluation (the demonstration, the band, grid and
  "back" points of ``J_s``) share one pass; the tangent rows are appended to
  the primal rows of the demonstration points.
* The parameter gradient is the hand-written reverse pass of that graph (first
  order in structure, so no double backward), and Adam runs on one flat
  parameter vector.

* With numba installed (optional), the per-point arithmetic between the
  layers (LayerNorm, the tanh derivatives, λ, ``V``, ``∇V``, their adjoints
  and the loss terms) runs in fused kernels (:mod:`._fast_numba`, compiled
  once and cached on disk); without it, or with ``PERIODIC_DS_NO_NUMBA=1``,
  the same formulas run as NumPy expressions.

The results equal the autograd reference up to floating-point rounding; the
tests compare gradients (float64, to ~1e-10) and short training trajectories,
with and without the numba kernels.

Measured on the 2-core development machine (RShape, 838 points, defaults),
per epoch: autograd ~15 ms; this module ~1.9 ms with NumPy only, ~1.4 ms
with the numba kernels (2000 epochs in ~3 s).
"""

from __future__ import annotations

import numpy as np

__all__ = ["FlatEnergy", "forward", "backward", "energy_and_gradient"]


class FlatEnergy:
    """The parameters of a :class:`NeumEnergy` in one flat NumPy vector.

    Layout (width ``H``): ``center (2)``, the rotation network ``W1 (H,3)``,
    ``b1``, LayerNorm ``gamma``, ``beta``, ``W2 (H,H)``, ``b2``, ``W3 (1,H)``,
    ``b3 (1)``; then the direction networks stacked as ``Wa (3,H,2)``,
    ``ba (3,H)``, ``Wb (3,H,H)``, ``bb (3,H)``, ``Wc (3,2,H)``, ``bc (3,2)``
    (index 0 = ω, 1 = α, 2 = β).  ``views`` are NumPy views into ``flat``.
    """

    # (name, torch parameter names (one per stacked slot), shape builder)
    _SPEC = (
        ("center", ("center",), lambda h: (2,)),
        ("W1", ("theta_net.0.weight",), lambda h: (h, 3)),
        ("b1", ("theta_net.0.bias",), lambda h: (h,)),
        ("gamma", ("theta_net.1.weight",), lambda h: (h,)),
        ("beta_ln", ("theta_net.1.bias",), lambda h: (h,)),
        ("W2", ("theta_net.3.weight",), lambda h: (h, h)),
        ("b2", ("theta_net.3.bias",), lambda h: (h,)),
        ("W3", ("theta_net.5.weight",), lambda h: (1, h)),
        ("b3", ("theta_net.5.bias",), lambda h: (1,)),
        ("Wa", tuple(f"{n}_net.0.weight" for n in ("omega", "alpha", "beta")), lambda h: (3, h, 2)),
        ("ba", tuple(f"{n}_net.0.bias" for n in ("omega", "alpha", "beta")), lambda h: (3, h)),
        ("Wb", tuple(f"{n}_net.2.weight" for n in ("omega", "alpha", "beta")), lambda h: (3, h, h)),
        ("bb", tuple(f"{n}_net.2.bias" for n in ("omega", "alpha", "beta")), lambda h: (3, h)),
        ("Wc", tuple(f"{n}_net.4.weight" for n in ("omega", "alpha", "beta")), lambda h: (3, 2, h)),
        ("bc", tuple(f"{n}_net.4.bias" for n in ("omega", "alpha", "beta")), lambda h: (3, 2)),
    )
    #: weight matrices of ``J_θ`` (``weight_penalty``: 2-D weights, not LayerNorm's)
    WEIGHTS = ("W1", "W2", "W3", "Wa", "Wb", "Wc")

    def __init__(self, width: int, eta: float, ln_eps: float = 1e-5, dtype=np.float64, flat=None):
        self.width = int(width)
        self.eta = float(eta)
        self.ln_eps = float(ln_eps)
        shapes = [(name, spec(self.width)) for name, _, spec in self._SPEC]
        sizes = [int(np.prod(s)) for _, s in shapes]
        self.size = int(sum(sizes))
        self.slices = {}
        o = 0
        for (name, shape), n in zip(shapes, sizes):
            self.slices[name] = (slice(o, o + n), shape)
            o += n
        self.flat = np.zeros(self.size, dtype) if flat is None else np.ascontiguousarray(flat, dtype)
        self.views = self.view(self.flat)
        #: 1 on the entries of the weight matrices of ``J_θ``, 0 elsewhere
        self.weight_mask = np.zeros(self.size, self.flat.dtype)
        for k in self.WEIGHTS:
            self.weight_mask[self.slices[k][0]] = 1.0

    def view(self, flat):
        """Named views of a vector with this layout (parameters or gradients)."""
        return {k: flat[s].reshape(shape) for k, (s, shape) in self.slices.items()}

    @property
    def dtype(self):
        return self.flat.dtype

    # -- torch interop -------------------------------------------------------
    @classmethod
    def from_module(cls, energy, dtype=None) -> "FlatEnergy":
        """Copy the parameters of a :class:`NeumEnergy` (dtype defaults to the module's)."""
        params = dict(energy.named_parameters())
        ref = params["center"]
        if dtype is None:
            dtype = np.float32 if ref.dtype.is_floating_point and ref.element_size() == 4 else np.float64
        self = cls(energy.width, energy.eta, ln_eps=float(energy.theta_net[1].eps), dtype=dtype)
        for name, tnames, _ in self._SPEC:
            v = self.views[name]
            for k, tn in enumerate(tnames):
                arr = params[tn].detach().cpu().numpy()
                (v if len(tnames) == 1 else v[k])[...] = arr.reshape(v.shape if len(tnames) == 1 else v.shape[1:])
        return self

    def trainable_mask(self, energy) -> np.ndarray:
        """Boolean mask over ``flat``: entries whose torch parameter requires grad."""
        params = dict(energy.named_parameters())
        mask = np.zeros(self.size, bool)
        for name, tnames, _ in self._SPEC:
            s, shape = self.slices[name]
            m = mask[s].reshape(shape)
            for k, tn in enumerate(tnames):
                (m if len(tnames) == 1 else m[k])[...] = bool(params[tn].requires_grad)
        return mask

    def to_module(self, energy):
        """Write the parameters back into ``energy`` (in place, keeping its dtype)."""
        import torch

        params = dict(energy.named_parameters())
        with torch.no_grad():
            for name, tnames, _ in self._SPEC:
                v = self.views[name]
                for k, tn in enumerate(tnames):
                    p = params[tn]
                    src = v if len(tnames) == 1 else v[k]
                    p.copy_(torch.as_tensor(np.ascontiguousarray(src).reshape(p.shape), dtype=p.dtype))
        return energy


_KERNELS = None
_KERNELS_FAILED = False


def _kernels():
    """The numba kernels of :mod:`._fast_numba`, or None (numba missing, or ``PERIODIC_DS_NO_NUMBA=1``)."""
    global _KERNELS, _KERNELS_FAILED
    import os

    if os.environ.get("PERIODIC_DS_NO_NUMBA", "").strip() not in ("", "0"):
        return None
    if _KERNELS is None and not _KERNELS_FAILED:
        try:
            from . import _fast_numba

            _KERNELS = _fast_numba
        except ImportError:
            _KERNELS_FAILED = True
    return _KERNELS


_ONES: dict = {}


def _ones(n, dt):
    """Cached ones vector (sums over the short feature axis as BLAS products)."""
    key = (int(n), np.dtype(dt).str)
    v = _ONES.get(key)
    if v is None:
        if len(_ONES) > 64:
            _ONES.clear()
        v = _ONES[key] = np.ones(int(n), dt)
    return v


def _fsum(a):
    """Sum over the leading (feature) axis of ``(K, ...)``."""
    k = a.shape[0]
    return (_ones(k, a.dtype) @ a.reshape(k, -1)).reshape(a.shape[1:])


def _dot2(a, b):
    """Dot product over the leading axis of ``(2, ...)`` arrays."""
    return a[0] * b[0] + a[1] * b[1]


def _tanh_tangents(q, M, nd, nt, K):
    """A tanh layer with its tangents: ``p[..., :M] = tanh(q[..., :M])``, ``E = 1 − p²`` of shape ``(B, H, M)``
    and the ``nt`` tangent blocks ``p[..., M + t nd + i] = q[..., M + t nd + i] E[..., i]``; ``q`` is
    ``(B, H, M + nt nd)``.  The compiled :func:`tanh_tail` does the tail when ``K`` is given."""
    B, H = q.shape[:2]
    p = np.empty_like(q)
    p[..., :M] = np.tanh(q[..., :M])
    if K is not None:
        E = np.empty((B, H, M), q.dtype)
        K.tanh_tail(p, q, E, M, nd, nt, _ones(H, q.dtype))
    else:
        E = 1.0 - p[..., :M] * p[..., :M]
        if nd:
            p[..., M:] = (q[..., M:].reshape(B, H, nt, nd) * E[:, :, None, :nd]).reshape(B, H, nt * nd)
    return p, E


def _softplus(o):
    """torch's softplus (beta 1, threshold 20) and its derivative; ``big`` masks ``o > 20`` (or is None)."""
    if np.any(o > 20.0):
        z = np.exp(np.minimum(o, 20.0))
        big = o > 20.0
        sp = np.where(big, o, np.log1p(z))
        sig = np.where(big, 1.0, z / (z + 1.0)).astype(o.dtype, copy=False)
        return sp, sig, big
    z = np.exp(o)
    return np.log1p(z), z / (z + 1.0), None


def _dsig(sig, big):
    """Derivative of the softplus derivative: σ(1 − σ), zero above the threshold."""
    ds = sig * (1.0 - sig)
    return ds if big is None else np.where(big, 0.0, ds).astype(sig.dtype, copy=False)


def _ln_numpy(fe, h1, M, nd):
    """LayerNorm of the rotation network with its tangents, and ``a1 = tanh(γ n̂ + β)`` (primal columns)."""
    P = fe.views
    H = fe.width
    hp = h1[:, :M]
    d = hp - _fsum(hp) / H
    var = _fsum(d * d) / H
    s = 1.0 / np.sqrt(var + fe.ln_eps)
    nh = np.empty_like(h1)
    np.multiply(d, s, out=nh[:, :M])
    a1 = np.empty_like(h1)
    a1[:, :M] = np.tanh(nh[:, :M] * P["gamma"][:, None] + P["beta_ln"][:, None])
    if nd:
        ht = h1[:, M:].reshape(H, 2, nd)
        dd = ht - (_fsum(ht) / H)  # ḋ
        dn = d[:, None, :nd]
        mt = _fsum(dd * dn) / H  # mean(d ḋ), (2, nd)
        sd = s[:nd]
        nh[:, M:] = (sd * dd - (sd**3 * mt) * dn).reshape(H, 2 * nd)
    else:
        dd = mt = None
    return d, s, nh, dd, mt, a1


# Layout: every array is feature-major, ``(features, points)``, so that the
# elementwise work runs along the long, contiguous point axis.  Columns
# ``[0, M)`` are the primal values at all points; tangent columns follow:
# two for the rotation network (∂/∂x1 then ∂/∂x2 at the first ``nd``
# points), one for the direction networks (∂/∂φ along ŷ⊥).


def forward(fe: FlatEnergy, X, nd: int, grad: bool = True):
    """``V`` at all points ``X (M, 2)`` and ``∇V`` at the first ``nd``.

    Returns ``V (M,)``, ``g (nd, 2)`` (``None`` without ``grad``) and a cache
    for :func:`backward`.
    """
    P = fe.views
    dt = fe.dtype
    X = np.asarray(X, dt)
    M = len(X)
    nd = int(nd) if grad else 0
    H = fe.width
    tiny = float(np.finfo(dt).tiny)
    cen = P["center"]

    xb = np.empty((2, M), dt)
    np.subtract(X[:, 0], cen[0], out=xb[0])
    np.subtract(X[:, 1], cen[1], out=xb[1])
    # ---- rotation network θ(‖x̄‖², x̄)
    U = np.empty((3, M + 2 * nd), dt)
    np.multiply(xb[0], xb[0], out=U[0, :M])
    U[0, :M] += xb[1] * xb[1]
    U[1:, :M] = xb
    if nd:
        np.multiply(xb[0, :nd], 2.0, out=U[0, M:M + nd])
        np.multiply(xb[1, :nd], 2.0, out=U[0, M + nd:])
        U[1, M:M + nd] = 1.0
        U[2, M:M + nd] = 0.0
        U[1, M + nd:] = 0.0
        U[2, M + nd:] = 1.0
    h1 = P["W1"] @ U  # (H, M + 2nd)
    h1[:, :M] += P["b1"][:, None]
    # LayerNorm over the H features (biased variance, eps inside the root) with its tangent
    K = _kernels()
    gam = P["gamma"][:, None]
    if K is not None:
        d = np.empty((H, M), dt)
        s = np.empty(M, dt)
        nh = np.empty_like(h1)
        dd = np.empty((H, 2, nd), dt)
        mt = np.empty((2, nd), dt)
        pre = np.empty((H, M), dt)
        K.ln_forward(h1, M, nd, fe.ln_eps, P["gamma"], P["beta_ln"], d, s, nh, dd, mt, pre)
        a1 = np.empty_like(h1)
        np.tanh(pre, out=a1[:, :M])
        if not nd:
            dd = mt = None
    else:
        d, s, nh, dd, mt, a1 = _ln_numpy(fe, h1, M, nd)
    D1 = np.empty((H, M), dt) if K is not None else 1.0 - a1[:, :M] * a1[:, :M]
    if K is not None:
        K.tanh_tail(a1[None], nh[None], D1[None], M, nd, 2, P["gamma"])
    elif nd:
        a1[:, M:] = (nh[:, M:].reshape(H, 2, nd) * gam[:, :, None] * D1[:, None, :nd]).reshape(H, 2 * nd)
    h2 = P["W2"] @ a1
    h2[:, :M] += P["b2"][:, None]
    a2, D2 = (v[0] for v in _tanh_tangents(h2[None], M, nd, 2, K))
    th_all = P["W3"][0] @ a2
    th_all[:M] += P["b3"][0]
    th = th_all[:M]
    cs, sn = np.cos(th), np.sin(th)
    y = np.empty((2, M), dt)
    y[0] = cs * xb[0] + sn * xb[1]
    y[1] = cs * xb[1] - sn * xb[0]
    ry2 = y[0] * y[0] + y[1] * y[1]
    r = np.sqrt(ry2 + tiny)
    yh = y / r
    # ---- direction networks, batched: primal columns [0, M), angular tangent columns [M, M + nd)
    Yin = np.empty((2, M + nd), dt)
    Yin[:, :M] = yh
    if nd:
        np.negative(yh[1, :nd], out=Yin[0, M:])
        Yin[1, M:] = yh[0, :nd]
    q1 = np.matmul(P["Wa"], Yin)  # (3, H, M + nd)
    q1[:, :, :M] += P["ba"][:, :, None]
    p1, E1 = _tanh_tangents(q1, M, nd, 1, K)
    q2 = np.matmul(P["Wb"], p1)
    q2[:, :, :M] += P["bb"][:, :, None]
    p2, E2 = _tanh_tangents(q2, M, nd, 1, K)
    o = np.matmul(P["Wc"], p2)  # (3, 2, M + nd)
    o[:, :, :M] += P["bc"][:, :, None]
    sp_w, sig_w, big_w = _softplus(o[0, :, :M])
    sp_a, sig_a, big_a = _softplus(o[1, :, :M])
    if K is not None:  # fused per-point arithmetic (same formulas as below)
        be = o[2, :, :M]
        tz = np.tanh((sp_a + 1e-6) * r + be)
        tb = np.tanh(be)
        thd = th_all[M:].reshape(2, nd)
        lam = np.empty(M, dt)
        V = np.empty(M, dt)
        g = np.empty((nd, 2), dt)
        no = np.zeros((2, M), bool)
        K.head_forward(o, M, nd, sp_w, sp_a, sig_w, sig_a, tz, tb, r, ry2, y, yh, cs, sn, thd, fe.eta, lam, V, g)
        cache = dict(M=M, nd=nd, xb=xb, U=U, d=d, s=s, nh=nh, dd=dd, mt=mt, a1=a1, D1=D1, h2=h2, a2=a2, D2=D2,
                     cs=cs, sn=sn, y=y, ry2=ry2, r=r, yh=yh, Yin=Yin, q1=q1, p1=p1, E1=E1, q2=q2, p2=p2, E2=E2,
                     o=o, sp_w=sp_w, sp_a=sp_a, sig_w=sig_w, sig_a=sig_a,
                     big_w=no if big_w is None else big_w, big_a=no if big_a is None else big_a,
                     tz=tz, tb=tb, lam=lam, thd=thd, fused=True)
        return V, (g if nd else None), cache
    om = sp_w + 1e-6
    al = sp_a + 1e-6
    be = o[2, :, :M]
    z = al * r + be
    tz = np.tanh(z)
    tb = np.tanh(be)
    br = tz - tb
    lam = _dot2(om, br) + fe.eta * ry2
    V = lam * lam * ry2
    cache = dict(M=M, nd=nd, xb=xb, U=U, d=d, s=s, nh=nh, dd=dd, mt=mt, a1=a1, D1=D1, h2=h2, a2=a2, D2=D2,
                 cs=cs, sn=sn, y=y, ry2=ry2, r=r, yh=yh, Yin=Yin, q1=q1, p1=p1, E1=E1, q2=q2, p2=p2, E2=E2,
                 o=o, sig_w=sig_w, sig_a=sig_a, big_w=big_w, big_a=big_a, om=om, al=al, tz=tz, tb=tb, br=br,
                 lam=lam)
    if not nd:
        return V, None, cache
    # ---- closed-form gradient at the first nd points
    yd, yhd, rd, ry2d, lamd = y[:, :nd], yh[:, :nd], r[:nd], ry2[:nd], lam[:nd]
    omd, ald = om[:, :nd], al[:, :nd]
    tzd, tbd = tz[:, :nd], tb[:, :nd]
    dz = 1.0 - tzd * tzd
    db = 1.0 - tbd * tbd
    om_p = sig_w[:, :nd] * o[0, :, M:]  # ∂ω/∂φ
    al_p = sig_a[:, :nd] * o[1, :, M:]
    be_p = o[2, :, M:]
    Pp = al_p * rd + be_p
    Lr = _dot2(omd * ald, dz)
    Lp = _dot2(om_p, br[:, :nd]) + _dot2(omd, dz * Pp - db * be_p)
    A = 2.0 * lamd * ry2d
    e = Yin[:, M:]
    Lpr = Lp / rd
    Q = Lr * yhd + Lpr * e + (2.0 * fe.eta) * yd
    G = A * Q + (2.0 * lamd * lamd) * yd  # ∂V/∂y
    Gp = G[1] * yd[0] - G[0] * yd[1]
    thd = th_all[M:].reshape(2, nd)  # ∂θ/∂x_t
    csd, snd = cs[:nd], sn[:nd]
    g = np.empty((nd, 2), dt)
    g[:, 0] = csd * G[0] - snd * G[1] - Gp * thd[0]
    g[:, 1] = snd * G[0] + csd * G[1] - Gp * thd[1]
    cache.update(dz=dz, db=db, om_p=om_p, al_p=al_p, be_p=be_p, Pp=Pp, Lr=Lr, Lp=Lp, A=A, e=e, Q=Q, G=G,
                 Gp=Gp, thd=thd)
    return V, g, cache


def backward(fe: FlatEnergy, cache, Vbar, gbar=None, out=None):
    """Gradient of ``Σ Vbar·V + Σ gbar·∇V`` with respect to the flat parameters.

    ``Vbar (M,)`` and ``gbar (nd, 2)`` are the adjoints of the outputs of
    :func:`forward`; the result has the layout of ``fe.flat``.
    """
    dt = fe.dtype
    M, nd = cache["M"], cache["nd"]
    grad = np.zeros(fe.size, dt) if out is None else out
    Gv = fe.view(grad)
    c = cache
    Vbar = np.ascontiguousarray(Vbar, dt)
    if c.get("fused"):
        return _backward_fused(fe, c, Vbar, gbar, grad, Gv)
    y, yh, r, ry2, lam = c["y"], c["yh"], c["r"], c["ry2"], c["lam"]
    om, al, br, tz, tb = c["om"], c["al"], c["br"], c["tz"], c["tb"]
    xb, cs, sn = c["xb"], c["cs"], c["sn"]
    # adjoints of the primal quantities (all M points; 2-vectors as (2, M))
    y_b = np.zeros((2, M), dt)
    yh_b = np.zeros((2, M), dt)
    r_b = np.zeros(M, dt)
    ry2_b = lam * lam * Vbar
    lam_b = 2.0 * lam * ry2 * Vbar
    om_b = np.zeros((2, M), dt)
    al_b = np.zeros((2, M), dt)
    br_b = np.zeros((2, M), dt)
    tz_b = np.zeros((2, M), dt)
    tb_b = np.zeros((2, M), dt)
    cs_b = np.zeros(M, dt)
    sn_b = np.zeros(M, dt)
    th_b = np.zeros(M + 2 * nd, dt)  # θ and its two tangents
    o_b = np.zeros((3, 2, M + nd), dt)  # direction outputs and their angular tangent
    e_b = None
    if nd and gbar is not None:
        gb = np.ascontiguousarray(np.asarray(gbar, dt).T)  # (2, nd)
        G, Gp, thd, Q, A = c["G"], c["Gp"], c["thd"], c["Q"], c["A"]
        csd, snd = cs[:nd], sn[:nd]
        yd, yhd, rd, e = y[:, :nd], yh[:, :nd], r[:nd], c["e"]
        lamd, ry2d = lam[:nd], ry2[:nd]
        # g_t = (Rᵀ G)_t − Gp θ̇_t
        G_b = np.empty((2, nd), dt)
        G_b[0] = csd * gb[0] + snd * gb[1]
        G_b[1] = csd * gb[1] - snd * gb[0]
        cs_b[:nd] += gb[0] * G[0] + gb[1] * G[1]
        sn_b[:nd] += gb[1] * G[0] - gb[0] * G[1]
        Gp_b = -(gb[0] * thd[0] + gb[1] * thd[1])
        th_b[M:M + nd] = -gb[0] * Gp
        th_b[M + nd:] = -gb[1] * Gp
        # Gp = G2 y1 − G1 y2
        G_b[0] -= Gp_b * yd[1]
        G_b[1] += Gp_b * yd[0]
        y_b[0, :nd] += Gp_b * G[1]
        y_b[1, :nd] -= Gp_b * G[0]
        # G = A Q + 2 λ² y
        A_b = _dot2(G_b, Q)
        Q_b = A * G_b
        B_b = _dot2(G_b, yd)
        y_b[:, :nd] += (2.0 * lamd * lamd) * G_b
        # Q = Λ_r ŷ + (Λ_φ / r) e + 2η y
        Lr, Lp = c["Lr"], c["Lp"]
        Lr_b = _dot2(Q_b, yhd)
        Qe = _dot2(Q_b, e)
        Lp_b = Qe / rd
        r_b[:nd] -= Lp * Qe / (rd * rd)
        yh_b[:, :nd] += Lr * Q_b
        e_b = (Lp / rd) * Q_b
        y_b[:, :nd] += (2.0 * fe.eta) * Q_b
        # A = 2 λ r², B = 2 λ²
        lam_b[:nd] += 2.0 * ry2d * A_b + 4.0 * lamd * B_b
        ry2_b[:nd] += 2.0 * lamd * A_b
        # Λ_φ = Σ [ω_φ br + ω (dz P − db β_φ)],  P = α_φ r + β_φ
        dz, db, om_p, al_p, be_p, Pp = c["dz"], c["db"], c["om_p"], c["al_p"], c["be_p"], c["Pp"]
        omd, ald = om[:, :nd], al[:, :nd]
        om_p_b = Lp_b * br[:, :nd]
        br_b[:, :nd] += Lp_b * om_p
        om_b[:, :nd] += Lp_b * (dz * Pp - db * be_p)
        Lo = Lp_b * omd
        dz_b = Lo * Pp
        P_b = Lo * dz
        db_b = -Lo * be_p
        be_p_b = P_b - Lo * db
        al_p_b = P_b * rd
        r_b[:nd] += _dot2(P_b, al_p)
        # Λ_r = Σ ω α dz
        om_b[:, :nd] += Lr_b * ald * dz
        al_b[:, :nd] += Lr_b * omd * dz
        dz_b += Lr_b * omd * ald
        tz_b[:, :nd] -= 2.0 * tz[:, :nd] * dz_b
        tb_b[:, :nd] -= 2.0 * tb[:, :nd] * db_b
        # ω_φ = σ(o_ω) ȯ_ω, α_φ = σ(o_α) ȯ_α, β_φ = ȯ_β
        o = c["o"]
        sw, sa = c["sig_w"][:, :nd], c["sig_a"][:, :nd]
        np.multiply(om_p_b, sw, out=o_b[0, :, M:])
        np.multiply(al_p_b, sa, out=o_b[1, :, M:])
        o_b[2, :, M:] = be_p_b
        bw, ba_ = c["big_w"], c["big_a"]
        dsw = _dsig(sw, None if bw is None else bw[:, :nd])
        dsa = _dsig(sa, None if ba_ is None else ba_[:, :nd])
        o_b[0, :, :nd] += om_p_b * o[0, :, M:] * dsw
        o_b[1, :, :nd] += al_p_b * o[1, :, M:] * dsa
    # primal chain: V = λ² r², λ = Σ ω br + η r², br = tanh(α r + β) − tanh β
    ry2_b += fe.eta * lam_b
    om_b += lam_b * br
    br_b += lam_b * om
    tz_b += br_b
    tb_b -= br_b
    z_b = tz_b * (1.0 - tz * tz)
    al_b += z_b * r
    r_b += _dot2(z_b, al)
    o_b[0, :, :M] += om_b * c["sig_w"]
    o_b[1, :, :M] += al_b * c["sig_a"]
    o_b[2, :, :M] += tb_b * (1.0 - tb * tb) + z_b
    Yin_b = _dirnets_backward(fe, c, o_b, Gv)
    yh_b += Yin_b[:, :M]
    if nd:
        e_b = Yin_b[:, M:] if e_b is None else e_b + Yin_b[:, M:]
        # e = ŷ⊥ = (−ŷ2, ŷ1)
        yh_b[0, :nd] += e_b[1]
        yh_b[1, :nd] -= e_b[0]
    # ŷ = y / r, r = sqrt(r² + tiny), r² = y·y
    y_b += yh_b / r
    r_b -= _dot2(yh_b, y) / (r * r)
    ry2_b += r_b / (2.0 * r)
    y_b += (2.0 * ry2_b) * y
    # y = R(θ) x̄
    cs_b += y_b[0] * xb[0] + y_b[1] * xb[1]
    sn_b += y_b[0] * xb[1] - y_b[1] * xb[0]
    xb_b = np.empty((2, M), dt)
    xb_b[0] = cs * y_b[0] - sn * y_b[1]
    xb_b[1] = sn * y_b[0] + cs * y_b[1]
    th_b[:M] = cs * sn_b - sn * cs_b
    xb_b += _theta_backward(fe, c, th_b, Gv)
    Gv["center"][...] = -xb_b.sum(-1)
    return grad


def _dirnets_backward(fe, c, o_b, Gv):
    """Backward of the batched direction networks from the adjoint ``o_b (3, 2, M + nd)``; returns ``Yin_b``."""
    P = fe.views
    M, nd = c["M"], c["nd"]
    # direction networks (batched over the 3 networks; columns: primal then tangent)
    p1, p2, q1, q2, E1, E2, Yin = c["p1"], c["p2"], c["q1"], c["q2"], c["E1"], c["E2"], c["Yin"]
    Gv["Wc"][...] = np.matmul(o_b, p2.transpose(0, 2, 1))
    Gv["bc"][...] = o_b[:, :, :M].sum(-1)
    p2_b = np.matmul(P["Wc"].transpose(0, 2, 1), o_b)  # (3, H, M + nd)
    K = _kernels() if c.get("fused") else None
    if K is not None:
        K.tanh_tail_backward(p2_b, p2, q2, E2, M, nd, 1, _ones(fe.width, fe.dtype))
    else:
        if nd:
            p2_b[:, :, :nd] -= 2.0 * p2[:, :, :nd] * p2_b[:, :, M:] * q2[:, :, M:]
            p2_b[:, :, M:] *= E2[:, :, :nd]
        p2_b[:, :, :M] *= E2
    q2_b = p2_b
    Gv["Wb"][...] = np.matmul(q2_b, p1.transpose(0, 2, 1))
    Gv["bb"][...] = q2_b[:, :, :M].sum(-1)
    p1_b = np.matmul(P["Wb"].transpose(0, 2, 1), q2_b)
    if K is not None:
        K.tanh_tail_backward(p1_b, p1, q1, E1, M, nd, 1, _ones(fe.width, fe.dtype))
    else:
        if nd:
            p1_b[:, :, :nd] -= 2.0 * p1[:, :, :nd] * p1_b[:, :, M:] * q1[:, :, M:]
            p1_b[:, :, M:] *= E1[:, :, :nd]
        p1_b[:, :, :M] *= E1
    q1_b = p1_b
    Gv["Wa"][...] = np.matmul(q1_b, Yin.T)
    Gv["ba"][...] = q1_b[:, :, :M].sum(-1)
    Yb3 = np.matmul(P["Wa"].transpose(0, 2, 1), q1_b)
    Yin_b = Yb3[0] + Yb3[1] + Yb3[2]  # (2, M + nd)
    return Yin_b


def _theta_backward(fe, c, th_b, Gv):
    """Backward of the rotation network from ``th_b (M + 2 nd)``; returns the adjoint of x̄ (2, M)."""
    P = fe.views
    M, nd = c["M"], c["nd"]
    H = fe.width
    # rotation network (columns: primal, tangent 1, tangent 2)
    a1, a2, h2, D1, D2 = c["a1"], c["a2"], c["h2"], c["D1"], c["D2"]
    Gv["W3"][0] = a2 @ th_b
    Gv["b3"][0] = th_b[:M].sum()
    a2_b = np.multiply.outer(P["W3"][0], th_b)  # (H, M + 2nd)
    K = _kernels() if c.get("fused") else None
    if K is not None:
        K.tanh_tail_backward(a2_b[None], a2[None], h2[None], D2[None], M, nd, 2, _ones(H, fe.dtype))
    else:
        if nd:
            t_cols = a2_b[:, M:].reshape(H, 2, nd)
            h2t = h2[:, M:].reshape(H, 2, nd)
            a2_b[:, :nd] -= 2.0 * a2[:, :nd] * (t_cols[:, 0] * h2t[:, 0] + t_cols[:, 1] * h2t[:, 1])
            t_cols *= D2[:, None, :nd]
        a2_b[:, :M] *= D2
    h2_b = a2_b
    Gv["W2"][...] = h2_b @ a1.T
    Gv["b2"][...] = h2_b[:, :M].sum(-1)
    a1_b = P["W2"].T @ h2_b
    gam = P["gamma"][:, None]
    nh = c["nh"]
    if K is not None:
        K.tanh_tail_backward(a1_b[None], a1[None], nh[None], D1[None], M, nd, 2, P["gamma"])
    else:
        if nd:
            t_cols = a1_b[:, M:].reshape(H, 2, nd)
            n1t = nh[:, M:].reshape(H, 2, nd)
            a1_b[:, :nd] -= (2.0 * gam) * a1[:, :nd] * (t_cols[:, 0] * n1t[:, 0] + t_cols[:, 1] * n1t[:, 1])
            t_cols *= D1[:, None, :nd]
        a1_b[:, :M] *= D1
    n_b = a1_b
    d, s = c["d"], c["s"]
    if K is not None:
        h1_b = np.empty_like(n_b)
        dd = c["dd"] if nd else np.zeros((H, 2, 0), fe.dtype)
        mt = c["mt"] if nd else np.zeros((2, 0), fe.dtype)
        K.ln_backward(n_b, nh, P["gamma"], d, s, dd, mt, M, nd, h1_b, Gv["gamma"], Gv["beta_ln"])
        return _theta_first_layer_backward(fe, c, h1_b, Gv)
    Gv["gamma"][...] = (n_b * nh).sum(-1)
    Gv["beta_ln"][...] = n_b[:, :M].sum(-1)
    nh_b = n_b * gam
    d_b = nh_b[:, :M] * s
    s_b = _fsum(nh_b[:, :M] * d)
    h1_b = np.empty_like(nh_b)
    if nd:
        dd, mt = c["dd"], c["mt"]
        sd = s[:nd]
        dn = d[:, None, :nd]
        nt_b = nh_b[:, M:].reshape(H, 2, nd)
        ntd = _fsum(nt_b * dn)  # ṅ̂̄·d, (2, nd)
        s3 = sd**3
        ddb = sd * nt_b - (s3 * ntd / H) * dn
        d_b[:, :nd] -= s3 * (mt[0] * nt_b[:, 0] + mt[1] * nt_b[:, 1]
                             + (ntd[0] * dd[:, 0] + ntd[1] * dd[:, 1]) / H)
        ndd = _fsum(nt_b * dd)
        s_b[:nd] += ndd[0] + ndd[1] - 3.0 * sd * sd * (mt[0] * ntd[0] + mt[1] * ntd[1])
        h1_b[:, M:] = (ddb - _fsum(ddb) / H).reshape(H, 2 * nd)
    var_b = -0.5 * s**3 * s_b
    d_b += ((2.0 / H) * var_b) * d
    h1_b[:, :M] = d_b - _fsum(d_b) / H
    return _theta_first_layer_backward(fe, c, h1_b, Gv)


def _theta_first_layer_backward(fe, c, h1_b, Gv):
    """From the adjoint of the first layer's output to ``W1``, ``b1`` and the adjoint of x̄ (2, M)."""
    P = fe.views
    M, nd = c["M"], c["nd"]
    xb, U = c["xb"], c["U"]
    Gv["W1"][...] = h1_b @ U.T
    Gv["b1"][...] = h1_b[:, :M].sum(-1)
    U_b = P["W1"].T @ h1_b  # (3, M + 2nd)
    xb_b = U_b[1:, :M] + (2.0 * U_b[0, :M]) * xb
    if nd:
        xb_b[0, :nd] += 2.0 * U_b[0, M:M + nd]
        xb_b[1, :nd] += 2.0 * U_b[0, M + nd:]
    return xb_b


def _backward_fused(fe, c, Vbar, gbar, grad, Gv):
    """:func:`backward` with the per-point arithmetic in the numba kernels."""
    K = _kernels()
    dt = fe.dtype
    M, nd = c["M"], c["nd"]
    has_g = bool(nd and gbar is not None)
    gb = np.ascontiguousarray(gbar, dt) if has_g else np.zeros((max(nd, 1), 2), dt)
    o_b = np.empty((3, 2, M + nd), dt)
    y_b = np.empty((2, M), dt)
    yh_b = np.empty((2, M), dt)
    r_b = np.empty(M, dt)
    ry2_b = np.empty(M, dt)
    cs_b = np.empty(M, dt)
    sn_b = np.empty(M, dt)
    th_b = np.empty(M + 2 * nd, dt)
    K.head_backward(c["o"], M, nd, c["sp_w"], c["sp_a"], c["sig_w"], c["sig_a"], c["big_w"], c["big_a"], c["tz"],
                    c["tb"], c["r"], c["ry2"], c["y"], c["yh"], c["cs"], c["sn"], c["thd"], c["lam"], fe.eta, Vbar,
                    gb, has_g, o_b, y_b, yh_b, r_b, ry2_b, cs_b, sn_b, th_b)
    Yin_b = _dirnets_backward(fe, c, o_b, Gv)
    yh_b += Yin_b[:, :M]
    if nd:
        e_b = Yin_b[:, M:]
        yh_b[0, :nd] += e_b[1]
        yh_b[1, :nd] -= e_b[0]
    xb_b = np.empty((2, M), dt)
    K.rot_backward(M, yh_b, y_b, r_b, ry2_b, cs_b, sn_b, c["y"], c["r"], c["xb"], c["cs"], c["sn"], xb_b, th_b)
    xb_b += _theta_backward(fe, c, th_b, Gv)
    Gv["center"][...] = -xb_b.sum(-1)
    return grad


def energy_and_gradient(fe: FlatEnergy, X):
    """``V (M,)`` and ``∇V (M, 2)`` at ``X (M, 2)`` (NumPy, no autograd)."""
    X = np.asarray(X, fe.dtype).reshape(-1, 2)
    V, g, _ = forward(fe, X, len(X))
    return V, g

"""Hand-written forward, gradient and loss backward of :class:`NeumEnergy` (the compiled training tier).

The function is the torch reference's (:class:`periodic_ds.energy.NeumEnergy`,
eqs. 1-3); this module evaluates it and the exact parameter gradient of the
loss (eq. 7 plus ``J_s``, :func:`periodic_ds.energy.energy_loss`) without
autograd:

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
* The layers are BLAS products on ``(features, points)`` arrays; the per-point
  arithmetic between them (LayerNorm, the tanh derivatives, λ, ``V``, ``∇V``,
  their adjoints) runs in the numba kernels of :mod:`._fast_numba`.

The flat parameter layout (:func:`energy_layout`) is the one definition of
where each block of parameters lives; the run-time kernel
(:mod:`periodic_ds._runtime_numba`) receives its offsets from
:func:`layout_offsets`.

Two compiled V/∇V exist on purpose: this forward keeps every intermediate
for :func:`backward` and evaluates the loss's points as BLAS products, while
the run-time kernel (:func:`periodic_ds._runtime_numba.energy_block`) keeps
nothing and works on blocks of 32 states without allocating; each is the
faster one for its own job.  Both are tested against the torch reference.
"""

from __future__ import annotations

import numpy as np

from . import _fast_numba as K

__all__ = ["FlatEnergy", "energy_layout", "layout_offsets", "forward", "backward"]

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


def energy_layout(width: int) -> dict:
    """The flat parameter layout of an energy of width ``H``: ``name -> (slice, shape)``.

    Blocks in order: ``center (2)``, the rotation network ``W1 (H,3)``,
    ``b1 (H)``, LayerNorm ``gamma (H)``, ``beta_ln (H)``, ``W2 (H,H)``,
    ``b2 (H)``, ``W3 (1,H)``, ``b3 (1)``; then the direction networks stacked
    as ``Wa (3,H,2)``, ``ba (3,H)``, ``Wb (3,H,H)``, ``bb (3,H)``,
    ``Wc (3,2,H)``, ``bc (3,2)`` (index 0 = ω, 1 = α, 2 = β); each block
    row-major (C order).
    """
    h = int(width)
    out = {}
    o = 0
    for name, _, spec in _SPEC:
        shape = spec(h)
        n = int(np.prod(shape))
        out[name] = (slice(o, o + n), shape)
        o += n
    return out


def layout_offsets(width: int, names) -> np.ndarray:
    """Start offsets (int64) in the flat vector of the blocks ``names`` of :func:`energy_layout`."""
    lay = energy_layout(width)
    return np.array([lay[n][0].start for n in names], np.int64)


class FlatEnergy:
    """The parameters of a :class:`NeumEnergy` in one flat NumPy vector (layout :func:`energy_layout`).

    ``views`` are NumPy views into ``flat``; ``slices`` is :func:`energy_layout` of the width.
    """

    _SPEC = _SPEC
    #: weight matrices of ``J_θ`` (``weight_penalty``: 2-D weights, not LayerNorm's)
    WEIGHTS = ("W1", "W2", "W3", "Wa", "Wb", "Wc")

    def __init__(self, width: int, eta: float, ln_eps: float = 1e-5, dtype=np.float64, flat=None):
        self.width = int(width)
        self.eta = float(eta)
        self.ln_eps = float(ln_eps)
        self.slices = energy_layout(self.width)
        self.size = int(sum(s.stop - s.start for s, _ in self.slices.values()))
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
    def from_module(cls, energy, dtype=None) -> FlatEnergy:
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


def _tanh_tangents(q, M, nd, nt):
    """A tanh layer with its tangents: ``p[..., :M] = tanh(q[..., :M])``, ``E = 1 − p²`` of shape ``(B, H, M)``
    and the ``nt`` tangent blocks ``p[..., M + t nd + i] = q[..., M + t nd + i] E[..., i]``; ``q`` is
    ``(B, H, M + nt nd)``."""
    B, H = q.shape[:2]
    p = np.empty_like(q)
    p[..., :M] = np.tanh(q[..., :M])
    E = np.empty((B, H, M), q.dtype)
    K.tanh_tail(p, q, E, M, nd, nt, _ones(H, q.dtype))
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
    d = np.empty((H, M), dt)
    s = np.empty(M, dt)
    nh = np.empty_like(h1)
    dd = np.empty((H, 2, nd), dt)
    mt = np.empty((2, nd), dt)
    pre = np.empty((H, M), dt)
    K.ln_forward(h1, M, nd, fe.ln_eps, P["gamma"], P["beta_ln"], d, s, nh, dd, mt, pre)
    a1 = np.empty_like(h1)
    np.tanh(pre, out=a1[:, :M])
    D1 = np.empty((H, M), dt)
    K.tanh_tail(a1[None], nh[None], D1[None], M, nd, 2, P["gamma"])
    h2 = P["W2"] @ a1
    h2[:, :M] += P["b2"][:, None]
    a2, D2 = (v[0] for v in _tanh_tangents(h2[None], M, nd, 2))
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
    p1, E1 = _tanh_tangents(q1, M, nd, 1)
    q2 = np.matmul(P["Wb"], p1)
    q2[:, :, :M] += P["bb"][:, :, None]
    p2, E2 = _tanh_tangents(q2, M, nd, 1)
    o = np.matmul(P["Wc"], p2)  # (3, 2, M + nd)
    o[:, :, :M] += P["bc"][:, :, None]
    sp_w, sig_w, big_w = _softplus(o[0, :, :M])
    sp_a, sig_a, big_a = _softplus(o[1, :, :M])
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
                 tz=tz, tb=tb, lam=lam, thd=thd)
    return V, (g if nd else None), cache


def backward(fe: FlatEnergy, cache, Vbar, gbar=None, out=None):
    """Gradient of ``Σ Vbar·V + Σ gbar·∇V`` with respect to the flat parameters.

    ``Vbar (M,)`` and ``gbar (nd, 2)`` are the adjoints of the outputs of
    :func:`forward`; the result has the layout of ``fe.flat``.
    """
    dt = fe.dtype
    c = cache
    grad = np.zeros(fe.size, dt) if out is None else out
    Gv = fe.view(grad)
    Vbar = np.ascontiguousarray(Vbar, dt)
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


def _dirnets_backward(fe, c, o_b, Gv):
    """Backward of the batched direction networks from the adjoint ``o_b (3, 2, M + nd)``; returns ``Yin_b``."""
    P = fe.views
    M, nd = c["M"], c["nd"]
    # direction networks (batched over the 3 networks; columns: primal then tangent)
    p1, p2, q1, q2, E1, E2, Yin = c["p1"], c["p2"], c["q1"], c["q2"], c["E1"], c["E2"], c["Yin"]
    Gv["Wc"][...] = np.matmul(o_b, p2.transpose(0, 2, 1))
    Gv["bc"][...] = o_b[:, :, :M].sum(-1)
    p2_b = np.matmul(P["Wc"].transpose(0, 2, 1), o_b)  # (3, H, M + nd)
    K.tanh_tail_backward(p2_b, p2, q2, E2, M, nd, 1, _ones(fe.width, fe.dtype))
    q2_b = p2_b
    Gv["Wb"][...] = np.matmul(q2_b, p1.transpose(0, 2, 1))
    Gv["bb"][...] = q2_b[:, :, :M].sum(-1)
    p1_b = np.matmul(P["Wb"].transpose(0, 2, 1), q2_b)
    K.tanh_tail_backward(p1_b, p1, q1, E1, M, nd, 1, _ones(fe.width, fe.dtype))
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
    K.tanh_tail_backward(a2_b[None], a2[None], h2[None], D2[None], M, nd, 2, _ones(H, fe.dtype))
    h2_b = a2_b
    Gv["W2"][...] = h2_b @ a1.T
    Gv["b2"][...] = h2_b[:, :M].sum(-1)
    a1_b = P["W2"].T @ h2_b
    nh = c["nh"]
    K.tanh_tail_backward(a1_b[None], a1[None], nh[None], D1[None], M, nd, 2, P["gamma"])
    h1_b = np.empty_like(a1_b)
    K.ln_backward(a1_b, nh, P["gamma"], c["d"], c["s"], c["dd"], c["mt"], M, nd, h1_b, Gv["gamma"], Gv["beta_ln"])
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

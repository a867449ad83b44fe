"""Pure-PyTorch reference implementation of the torchlie math.

Same conventions and backward formulas as docs/api.md and the C++ kernels; serves non-CPU
devices and higher-order gradients.  Everything here is plain torch ops: any device, any leading
batch shape (zero-size included), float32 / float64, differentiable by autograd to second order
with finite values and gradients everywhere, including exactly v = 0 and rotation angle pi.

Equation numbers refer to Eade, "Lie Groups for Computer Vision" (the note).  Where the OCR'd
note and the definitions (exp = matrix exponential of hat(v), Adj_X a = vee(X hat(a) X^-1),
eq 17) disagree, the definitions win.

Numerics
--------
* "Safe where": every coefficient with a removable singularity (sin(t)/t, ...) is computed as
  where(small, series(x_small), closed(x_large)) where x_small is zeroed outside the small region
  and x_large is replaced by the threshold inside it, so neither branch ever sees an input that
  produces Inf/NaN (which would otherwise leak into gradients through 0 * Inf).
* Series are the full Taylor expansions of which the note's eq 154-169 are the first four terms,
  evaluated by Horner in theta^2 (never in theta) or in lambda.  The thresholds are per dtype
  (_LIMITS) and the number of terms is derived from them at import (_nterms) so that the
  truncation error at the threshold is below 1/8 of that dtype's unit roundoff.  Thresholds are
  large (theta < 2, |lambda| < 2) because the closed forms lose ~eps/theta^(2p) to cancellation
  (e.g. (1/6 - (theta - sin)/theta^3)/theta^2); polynomials are cheap, cancellation is not.
"""
from __future__ import annotations

import math
from fractions import Fraction

import torch

__all__ = [
    "hat", "vee", "vee_star", "ad", "exp", "log", "inv", "compose", "act", "act_jacobian",
    "adjoint", "adjoint_apply", "adjoint_transpose_apply", "jl", "jr", "jl_inv", "jr_inv",
    "exp_backward", "log_backward", "inv_backward", "compose_backward", "act_backward",
    "act_jacobian_backward", "adjoint_backward", "adjoint_apply_backward",
    "adjoint_transpose_apply_backward", "jacobian_backward",
]

# ----------------------------------------------------------------------------------------------
# Taylor-series tables
# ----------------------------------------------------------------------------------------------
_EPS = {torch.float32: 2.0 ** -24, torch.float64: 2.0 ** -53}

# Per-dtype branch limits:  t2 = theta^2 < t2  -> theta-series;  |lambda| < lam -> lambda-series;
# lambda^2 + theta^2 < r2 -> 2-D (theta, lambda) series of the Sim V coefficients;
# |q_v|^2 < n2 -> series of 2 atan2(n, w)/n in the SO3 log.  (The limits can be the same for
# both dtypes because the series length, not the limit, is what adapts to the dtype.)
_LIMITS = {
    torch.float32: dict(t2=4.0, lam=2.0, r2=1.0, n2=1e-2),
    torch.float64: dict(t2=4.0, lam=2.0, r2=1.0, n2=1e-2),
}

_NCOEF = 48


def _bernoulli(nmax):
    B = [Fraction(1)]
    for m in range(1, nmax + 1):
        B.append(-sum(math.comb(m + 1, k) * B[k] for k in range(m)) / (m + 1))
    return B


_B = _bernoulli(2 * _NCOEF + 2)

# name -> (limit key, coefficient list c_j of sum_j c_j x^j)
_SERIES = {
    # f_m(t2) = sum_j (-t2)^j/(2j+m)!: f1 = sin/t (eq 154), f2 = (1-cos)/t^2 (eq 156),
    # f3 = (t-sin)/t^3 (eq 158), f4 = (1/2 - f2)/t^2 (eq 160), f5 = (1/6 - f3)/t^2.
    **{f"f{m}": ("t2", [(-1) ** j / math.factorial(2 * j + m) for j in range(_NCOEF)])
       for m in range(1, 6)},
    # g_m(lam) = sum_i (-lam)^i/(i+m)!: g1 = (1-e^-l)/l (eq 164), g2 = (e^-l - 1 + l)/l^2
    # (eq 166), g3 = (1/2 - g2)/l (eq 168).
    **{f"g{m}": ("lam", [(-1) ** i / math.factorial(i + m) for i in range(_NCOEF)])
       for m in range(1, 4)},
    # cot(t2) = (1 - (t/2) cot(t/2))/t^2 = sum_{n>=1} (-1)^(n+1) B_2n t^(2n-2)/(2n)!  (eq 162;
    # the OCR'd first four terms 1/12, 1/720, 1/30240, 1/1209600 agree).  Radius t < 2 pi.
    "cot": ("t2", [float((-1) ** (n + 1) * _B[2 * n] / math.factorial(2 * n))
                   for n in range(1, _NCOEF + 1)]),
    # atan(x)/x = sum (-x^2)^j/(2j+1), used with x^2 = n^2/w^2 <= n2/(1-n2).
    "atan": ("n2", [(-1) ** j / (2 * j + 1) for j in range(_NCOEF)]),
}


def _nterms(coeffs, xmax, eps):
    tail = [0.0] * (len(coeffs) + 1)
    for j in reversed(range(len(coeffs))):
        tail[j] = tail[j + 1] + abs(coeffs[j]) * xmax ** j
    for n in range(1, len(coeffs)):
        if tail[n] <= eps * abs(coeffs[0]) / 8:
            return n
    raise RuntimeError("series too short")


def _xmax(name, lim):
    x = lim[_SERIES[name][0]]
    return x / (1.0 - x) if name == "atan" else x


_TABLE = {dt: {name: (lim[key], c[:_nterms(c, _xmax(name, lim), _EPS[dt])])
               for name, (key, c) in _SERIES.items()} for dt, lim in _LIMITS.items()}


def _n2d(eps, r=1.0):
    # max total degree N of the 2-D Sim series so that the dropped terms
    # sum_{N' > N} (N'/2 + 1) r^N' / (N'+1)! are below eps/8.
    for n in range(2, 60):
        if sum((m // 2 + 1) * r ** m / math.factorial(m + 1) for m in range(n + 1, 80)) < eps / 8:
            return n
    raise RuntimeError


_N2D = {dt: _n2d(_EPS[dt], math.sqrt(lim["r2"])) for dt, lim in _LIMITS.items()}


def _dt(dtype):
    return torch.float64 if dtype == torch.float64 else torch.float32


def _horner(x, coeffs):
    acc = torch.full_like(x, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * x + c
    return acc


def _taylor(name, x, closed):
    """where(|x| < limit, series(x), closed(x)), with safe inputs for both branches."""
    lim, coeffs = _TABLE[_dt(x.dtype)][name]
    small = x.abs() < lim
    xs = torch.where(small, x, torch.zeros_like(x))
    xl = torch.where(small, torch.full_like(x, lim), x)
    return torch.where(small, _horner(xs, coeffs), closed(xl))


def _fc(m, t2):  # closed forms of f_m (t2 bounded away from 0)
    th = t2.sqrt()
    if m == 1:
        return th.sin() / th
    if m == 2:
        h = (0.5 * th).sin() / th  # 1 - cos = 2 sin^2(t/2): no cancellation
        return 2 * h * h
    return (1.0 / math.factorial(m - 2) - _fc(m - 2, t2)) / t2


def _gc(m, lam):  # closed forms of g_m (lam bounded away from 0)
    if m == 1:
        return -torch.expm1(-lam) / lam
    return (1.0 / math.factorial(m - 1) - _gc(m - 1, lam)) / lam


def _f(m, t2):
    return _taylor(f"f{m}", t2, lambda x: _fc(m, x))


def _g(m, lam):
    return _taylor(f"g{m}", lam, lambda x: _gc(m, x))


def _cot(t2):
    # (1 - (t/2)cot(t/2))/t^2 = (1 - f1/(2 f2))/t^2 (eq 125, 162); = 1/pi^2 at t = pi.
    return _taylor("cot", t2, lambda x: (1 - _fc(1, x) / (2 * _fc(2, x))) / x)


def _series2d(lam, t2, c, nmax):
    # sum_{2j+i <= nmax} (-t2)^j (-lam)^i / (2j+i+c)!  (exact expansion of the Sim V integrals)
    acc = None
    for j in reversed(range(nmax // 2 + 1)):
        p = _horner(lam, [(-1) ** i / math.factorial(2 * j + i + c) for i in range(nmax - 2 * j + 1)])
        acc = p if acc is None else p - t2 * acc
    return acc


def _sim_coeffs(t2, lam):
    """Coefficients of V = int_0^1 e^{-lam(1-s)} e^{s W} ds for Sim2/Sim3.

    Returns (X, X2, Y, Z): Sim3 V = X I + Y W + Z W^2 (eq 146-150); Sim2 V = X2 I + theta Y J
    (eq 65-67).  Exact identities: X = g1(lam), X2 = sum (-lam)^m (-t2)^j/(2j+m+1)!,
    Y = sum .../(2j+m+2)!, Z = sum .../(2j+m+3)!.  Both theta and lam small: 2-D series; else the
    note's alpha-blends (verified against matrix_exp, and algebraically equal to the closed forms
    Y = (lam (A - X) + t2 B)/(lam^2 + t2), Z = (X - A + lam B)/(lam^2 + t2)).
    """
    dt = _dt(t2.dtype)
    small = (t2 + lam * lam) < _LIMITS[dt]["r2"]
    ts = torch.where(small, t2, torch.zeros_like(t2))
    ls = torch.where(small, lam, torch.zeros_like(lam))
    r2 = torch.where(small, torch.ones_like(t2), t2 + lam * lam)
    A, B, C, D = (_f(m, t2) for m in (1, 2, 3, 4))
    X, beta, gamma = (_g(m, lam) for m in (1, 2, 3))
    alpha = lam * lam / r2  # eq 64 / 143
    n = _N2D[dt]
    X2 = torch.where(small, _series2d(ls, ts, 1, n), alpha * X + (1 - alpha) * (A - lam * B))  # eq 65
    Y = torch.where(small, _series2d(ls, ts, 2, n), alpha * beta + (1 - alpha) * (B - lam * C))  # eq 66/147
    Z = torch.where(small, _series2d(ls, ts, 3, n), alpha * gamma + (1 - alpha) * (C - lam * D))  # eq 148
    return X, X2, Y, Z


# ----------------------------------------------------------------------------------------------
# generators, hat / vee
# ----------------------------------------------------------------------------------------------
_CACHE = {}


def _consts(g, dtype, device):
    """(G (k,n,n), <G_i,G_i> (k,), structure constants C (k,k,k): vee([G_i,G_j]) = C[i,j])."""
    key = (g.key, dtype, str(device))
    c = _CACHE.get(key)
    if c is None:
        G = torch.tensor(g.generators, dtype=torch.float64)
        nrm = (G * G).sum((-1, -2))
        comm = G[:, None] @ G[None] - G[None] @ G[:, None]
        C = torch.einsum("ijab,mab->ijm", comm, G) / nrm
        c = tuple(t.to(dtype=dtype, device=device) for t in (G, nrm, C))
        _CACHE[key] = c
    return c


def hat(g, v):
    G = _consts(g, v.dtype, v.device)[0]
    return torch.einsum("...k,kab->...ab", v, G)


def vee(g, M):
    G, nrm, _ = _consts(g, M.dtype, M.device)
    return torch.einsum("...ab,kab->...k", M, G) / nrm


def vee_star(g, w):
    G, nrm, _ = _consts(g, w.dtype, w.device)
    return torch.einsum("...k,kab->...ab", w / nrm, G)


def ad(g, v):
    """k x k matrix of w -> vee([hat v, hat w])."""
    C = _consts(g, v.dtype, v.device)[2]
    return torch.einsum("...i,ijm->...mj", v, C)


def _eye(n, like):
    return torch.eye(n, dtype=like.dtype, device=like.device).expand(*like.shape[:-2], n, n)


def _skew(w):  # eq 98
    a, b, c = w.unbind(-1)
    z = torch.zeros_like(a)
    return torch.stack([z, -c, b, c, z, -a, -b, a, z], -1).unflatten(-1, (3, 3))


def _rot2(c, s):  # [[c, -s], [s, c]]
    return torch.stack([c, -s, s, c], -1).unflatten(-1, (2, 2))


def _assemble(R, t, corner=None):
    """[[R, t], [0, corner]] (corner defaults to 1)."""
    if corner is None:
        corner = torch.ones_like(t[..., 0])
    top = torch.cat([R, t[..., None]], -1)
    bot = torch.cat([torch.zeros_like(t)[..., None, :], corner[..., None, None]], -1)
    return torch.cat([top, bot], -2)


def _mv(M, x):
    return (M @ x[..., None])[..., 0]


# ----------------------------------------------------------------------------------------------
# exp
# ----------------------------------------------------------------------------------------------
def _exp_so2(v):  # eq 39
    th = v[..., 0]
    return _rot2(th.cos(), th.sin())


def _exp_se2(v):  # eq 50-53: V = [[A, -tB], [tB, A]], A = sin t/t, tB = (1-cos t)/t
    u, th = v[..., :2], v[..., 2]
    t2 = th * th
    V = _rot2(_f(1, t2), th * _f(2, t2))
    return _assemble(_rot2(th.cos(), th.sin()), _mv(V, u))


def _exp_sim2(v):  # eq 59-68
    u, th, lam = v[..., :2], v[..., 2], v[..., 3]
    _, X2, Y, _ = _sim_coeffs(th * th, lam)
    V = _rot2(X2, th * Y)
    return _assemble(_rot2(th.cos(), th.sin()), _mv(V, u), torch.exp(-lam))


def _so3_parts(w):
    W = _skew(w)
    return W, W @ W, (w * w).sum(-1)[..., None, None]


def _exp_so3(w):  # eq 103
    W, W2, t2 = _so3_parts(w)
    return _eye(3, W) + _f(1, t2) * W + _f(2, t2) * W2


def _exp_se3(v):  # eq 123-124
    u, w = v[..., :3], v[..., 3:]
    W, W2, t2 = _so3_parts(w)
    I = _eye(3, W)
    R = I + _f(1, t2) * W + _f(2, t2) * W2
    V = I + _f(2, t2) * W + _f(3, t2) * W2
    return _assemble(R, _mv(V, u))


def _exp_sim3(v):  # eq 136-151
    u, w, lam = v[..., :3], v[..., 3:6], v[..., 6]
    W, W2, t2 = _so3_parts(w)
    I = _eye(3, W)
    R = I + _f(1, t2) * W + _f(2, t2) * W2
    X, _, Y, Z = _sim_coeffs(t2, lam[..., None, None])
    V = X * I + Y * W + Z * W2
    return _assemble(R, _mv(V, u), torch.exp(-lam))


_EXP = {"so2": _exp_so2, "se2": _exp_se2, "sim2": _exp_sim2, "so3": _exp_so3,
        "se3": _exp_se3, "sim3": _exp_sim3}


def exp(g, v):
    f = _EXP.get(g.key)
    if f is None:  # Aff2, SL3: no closed form (sections 6.3, 7.3)
        return torch.linalg.matrix_exp(hat(g, v))
    return f(v)


# ----------------------------------------------------------------------------------------------
# log
# ----------------------------------------------------------------------------------------------
def _log_so2_angle(X):
    return torch.atan2(X[..., 1, 0], X[..., 0, 0])  # in (-pi, pi]


def _log_so3(R):
    """Shepperd-style quaternion extraction, then theta = 2 atan2(|q_v|, q_w) with q_w >= 0.

    P = 4 q q^T written from R; its row i is 4 q_i q.  The row with the largest diagonal
    (4 q_i^2 >= 1 for a rotation) is normalised, so no square root or division by sin(theta).
    """
    r = R
    d0 = 1 + r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    d1 = 1 + r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2]
    d2 = 1 - r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2]
    d3 = 1 - r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2]
    a0, a1, a2 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s01, s02, s12 = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    P = torch.stack([d0, a0, a1, a2, a0, d1, s01, s02, a1, s01, d2, s12, a2, s02, s12, d3],
                    -1).unflatten(-1, (4, 4))
    idx = torch.stack([d0, d1, d2, d3], -1).argmax(-1)
    row = P.gather(-2, idx[..., None, None].expand(*idx.shape, 1, 4))[..., 0, :]
    q = row / torch.linalg.vector_norm(row, dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, qv = q[..., 0], q[..., 1:]
    n2 = (qv * qv).sum(-1)
    lim, coeffs = _TABLE[_dt(q.dtype)]["atan"]
    small = n2 < lim
    ws = torch.where(small, w, torch.ones_like(w))
    ser = 2 / ws * _horner(torch.where(small, n2, torch.zeros_like(n2)) / (ws * ws), coeffs)
    nl = torch.where(small, torch.full_like(n2, lim), n2).sqrt()
    big = 2 * torch.atan2(nl, w) / nl
    return torch.where(small, ser, big)[..., None] * qv


def _log_se2(X):  # u = V^-1 t, V^-1 = (t/2)cot(t/2) I - (t/2) J = (1 - t2 c) I - (t/2) J
    th = _log_so2_angle(X)
    t0, t1 = X[..., 0, 2], X[..., 1, 2]
    a, h = 1 - th * th * _cot(th * th), 0.5 * th
    return torch.stack([a * t0 + h * t1, a * t1 - h * t0, th], -1)


def _log_sim2(X):
    th = _log_so2_angle(X)
    lam = -torch.log(X[..., 2, 2])
    _, X2, Y, _ = _sim_coeffs(th * th, lam)
    b = th * Y
    det = X2 * X2 + b * b  # |V| = |int e^{-lam(1-s)} e^{i s theta} ds|^2 > 0 on the principal range
    t0, t1 = X[..., 0, 2], X[..., 1, 2]
    return torch.stack([(X2 * t0 + b * t1) / det, (X2 * t1 - b * t0) / det, th, lam], -1)


def _log_se3(X):  # eq 125
    w = _log_so3(X[..., :3, :3])
    t = X[..., :3, 3]
    W, W2, t2 = _so3_parts(w)
    Vi = _eye(3, W) - 0.5 * W + _cot(t2) * W2
    return torch.cat([_mv(Vi, t), w], -1)


def _log_sim3(X):
    w = _log_so3(X[..., :3, :3])
    lam = -torch.log(X[..., 3, 3])
    W, W2, t2 = _so3_parts(w)
    Xc, _, Y, Z = _sim_coeffs(t2, lam[..., None, None])
    V = Xc * _eye(3, W) + Y * W + Z * W2
    u = torch.linalg.solve(V, X[..., :3, 3:])[..., 0]
    return torch.cat([u, w, lam[..., None]], -1)


def _no_principal_log(A):
    """True where the 3x3 A has an eigenvalue on the closed negative real axis (within rounding).

    Characteristic cubic p(x) = x^3 - tr x^2 + c2 x - det.  det <= 0: p(0) >= 0 > p(-inf), a root
    in (-inf, 0].  det > 0: p(0) < 0 so negative roots come in pairs; they exist iff the local
    maximum x_- = (tr - sqrt(tr^2 - 3 c2))/3 is negative with p(x_-) >= 0.
    """
    tr = A.diagonal(dim1=-2, dim2=-1).sum(-1)
    c2 = 0.5 * (tr * tr - (A * A.mT).sum((-1, -2)))
    det = torch.linalg.det(A)
    disc = tr * tr - 3 * c2
    xm = (tr - disc.clamp_min(0).sqrt()) / 3
    p = ((xm - tr) * xm + c2) * xm - det
    scale = xm.abs() ** 3 + (tr * xm * xm).abs() + (c2 * xm).abs() + det.abs()
    neg_pair = (disc >= 0) & (xm < 0) & (p >= -64 * _EPS[torch.float64] * scale)
    return (det <= 0) | neg_pair | ~torch.isfinite(det)


def _fro(M):
    return torch.linalg.matrix_norm(M)


def _sqrtm_db(A):
    """Principal square root by the determinant-scaled Denman-Beavers iteration."""
    I = _eye(3, A)
    Y, Z = A, I
    for it in range(100):
        if it <= 6:  # determinant scaling only helps in the early, linear phase
            mu = ((torch.linalg.det(Y) * torch.linalg.det(Z)).abs() ** (-1.0 / 6))[..., None, None]
            Yn = 0.5 * (mu * Y + torch.linalg.inv(mu * Z))
            Zn = 0.5 * (mu * Z + torch.linalg.inv(mu * Y))
        else:
            Yn = 0.5 * (Y + torch.linalg.inv(Z))
            Zn = 0.5 * (Z + torch.linalg.inv(Y))
        step = _fro(Yn - Y) / _fro(Yn)
        Y, Z = Yn, Zn
        if it > 6 and not bool((step > 1e-9).any()):
            break  # quadratic convergence: one more step already happened at 1e-9 -> ~1e-18
    return 0.5 * (Y + torch.linalg.inv(Z))


def _logm3(X):
    """Principal log of 3x3 matrices by inverse scaling and squaring, in float64.

    Repeated Denman-Beavers square roots until ||A - I||_F <= 1/4, then the Gregory series
    log A = 2 atanh(Z), Z = (A - I)(A + I)^-1, ||Z|| <= 1/7: 11 odd terms give < 1e-19; times 2^k.
    NaN where no real principal log exists (the iteration would silently return a wrong real
    answer there).
    """
    A = X.to(torch.float64)
    I = _eye(3, A)
    bad = _no_principal_log(A)
    A = torch.where(bad[..., None, None], I, A)
    k = torch.zeros(A.shape[:-2], dtype=A.dtype, device=A.device)
    for _ in range(200):
        need = _fro(A - I) > 0.25
        if not bool(need.any()):
            break
        A = torch.where(need[..., None, None], _sqrtm_db(A), A)
        k = k + need.to(A.dtype)
    Z = torch.linalg.solve(A + I, A - I, left=False)  # (A - I)(A + I)^-1
    Z2 = Z @ Z
    S = (1.0 / 23) * I
    for j in reversed(range(11)):
        S = (1.0 / (2 * j + 1)) * I + Z2 @ S
    L = (2 * torch.exp2(k))[..., None, None] * (Z @ S)
    L = torch.where(bad[..., None, None], torch.full_like(L, float("nan")), L)
    return L.to(X.dtype)


_LOG = {"so2": lambda X: _log_so2_angle(X)[..., None], "se2": _log_se2, "sim2": _log_sim2,
        "so3": _log_so3, "se3": _log_se3, "sim3": _log_sim3}


def log(g, X):
    f = _LOG.get(g.key)
    if f is None:  # Aff2, SL3
        return vee(g, _logm3(X))
    return f(X)


# ----------------------------------------------------------------------------------------------
# inverse, compose, action
# ----------------------------------------------------------------------------------------------
def _inv2x2(A):
    a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    det = a * d - b * c
    return torch.stack([d, -b, -c, a], -1).unflatten(-1, (2, 2)) / det[..., None, None]


def _inv3x3(X):  # adjugate / det: rows of X^-1 are c1 x c2, c2 x c0, c0 x c1 over det
    c0, c1, c2 = X[..., :, 0], X[..., :, 1], X[..., :, 2]
    adj = torch.stack([torch.linalg.cross(c1, c2), torch.linalg.cross(c2, c0),
                       torch.linalg.cross(c0, c1)], -2)
    det = (c0 * adj[..., 0, :]).sum(-1)
    return adj / det[..., None, None]


def inv(g, X):
    if g.compact:  # eq 37, 93
        return X.mT
    if g.key == "sl3":
        return _inv3x3(X)
    d = g.point_dim
    R, t = X[..., :d, :d], X[..., :d, d]
    if g.key == "aff2":  # eq 72
        Ai = _inv2x2(R)
        return _assemble(Ai, -_mv(Ai, t))
    if g.key in ("se2", "se3"):  # eq 48, 114
        return _assemble(R.mT, -_mv(R.mT, t))
    s = 1 / X[..., d, d]  # Sim: eq 57, 132
    return _assemble(R.mT, -s[..., None] * _mv(R.mT, t), s)


def compose(g, X, Y):
    return X @ Y


def _hom(g, X, p):
    """(q = X [p;1] or X p, the lifted point, euclidean?)"""
    d, n = g.point_dim, g.matrix_size
    if p.shape[-1] == d and d < n:
        ph = torch.cat([p, torch.ones_like(p[..., :1])], -1)
        return _mv(X, ph), ph, True
    if p.shape[-1] == n:
        return _mv(X, p), p, False
    raise ValueError(f"{g.name}.act: expected points of shape (..., {d}) or (..., {n}), "
                     f"got {tuple(p.shape)}")


def act(g, X, p):
    q, _, euc = _hom(g, X, p)
    if euc:
        d = g.point_dim
        return q[..., :d] / q[..., d:]
    return q


def act_jacobian(g, X, p):
    """d act(exp(delta) X, p)/d delta at 0 = Dh(q) [G_1 q | ... | G_k q] (eq 35)."""
    G = _consts(g, X.dtype, X.device)[0]
    q, _, euc = _hom(g, X, p)
    M = torch.einsum("kab,...b->...ak", G, q)
    if not euc:
        return M
    d = g.point_dim
    qd = q[..., d, None, None]
    return M[..., :d, :] / qd - q[..., :d, None] * M[..., d:, :] / (qd * qd)


# ----------------------------------------------------------------------------------------------
# adjoint
# ----------------------------------------------------------------------------------------------
def _adj_conj(g, X):
    """Adj[:, j] = vee(X G_j X^-1) (eq 17; SL3 eq 91 is exactly this)."""
    G = _consts(g, X.dtype, X.device)[0]
    M = X[..., None, :, :] @ G @ inv(g, X)[..., None, :, :]
    return vee(g, M).mT


def _adj_so2(X):  # eq 44
    return torch.ones_like(X[..., :1, :1])


def _adj_se2(X):  # eq 55
    R, t = X[..., :2, :2], X[..., :2, 2]
    return _assemble(R, torch.stack([t[..., 1], -t[..., 0]], -1))


def _adj_sim2(X):  # eq 70 (verified against conjugation)
    R, t, s = X[..., :2, :2], X[..., :2, 2], 1 / X[..., 2, 2]
    t0, t1 = t[..., 0], t[..., 1]
    top = s[..., None, None] * torch.cat(
        [R, torch.stack([t1, -t0, -t0, -t1], -1).unflatten(-1, (2, 2))], -1)
    z = torch.zeros_like(t0)
    o = torch.ones_like(t0)
    bot = torch.stack([z, z, o, z, z, z, z, o], -1).unflatten(-1, (2, 4))
    return torch.cat([top, bot], -2)


def _adj_aff2(X):
    # eq 82 (the OCR drops row 4, the scale row, which is e_4^T since G_4 is central in gl(2)).
    a, b, x = X[..., 0, 0], X[..., 0, 1], X[..., 0, 2]
    c, d, y = X[..., 1, 0], X[..., 1, 1], X[..., 1, 2]
    f = 1 / (a * d - b * c)
    z, o = torch.zeros_like(a), torch.ones_like(a)
    rows = [
        [a, b, f * y * (a * a + b * b) - f * x * (a * c + b * d), -x,
         f * y * (2 * a * b) - f * x * (a * d + b * c), f * x * (a * c - b * d) - f * y * (a * a - b * b)],
        [c, d, f * y * (a * c + b * d) - f * x * (c * c + d * d), -y,
         f * y * (a * d + b * c) - f * x * (2 * c * d), f * x * (c * c - d * d) - f * y * (a * c - b * d)],
        [z, z, 0.5 * f * (a * a + b * b + c * c + d * d), z, f * (a * b + c * d),
         0.5 * f * (-a * a + b * b - c * c + d * d)],
        [z, z, z, o, z, z],
        [z, z, f * (a * c + b * d), z, f * (a * d + b * c), f * (b * d - a * c)],
        [z, z, 0.5 * f * (-a * a - b * b + c * c + d * d), z, f * (c * d - a * b),
         0.5 * f * (a * a - b * b - c * c + d * d)],
    ]
    return torch.stack([e for r in rows for e in r], -1).unflatten(-1, (6, 6))


def _adj_se3(X):  # eq 127
    R, t = X[..., :3, :3], X[..., :3, 3]
    z = torch.zeros_like(R)
    return torch.cat([torch.cat([R, _skew(t) @ R], -1), torch.cat([z, R], -1)], -2)


def _adj_sim3(X):  # eq 153
    R, t, s = X[..., :3, :3], X[..., :3, 3], 1 / X[..., 3, 3]
    sc = s[..., None, None]
    z3, z1 = torch.zeros_like(R), torch.zeros_like(t)[..., None]
    top = torch.cat([sc * R, sc * (_skew(t) @ R), -sc * t[..., None]], -1)
    mid = torch.cat([z3, R, z1], -1)
    bot = torch.cat([torch.zeros_like(top[..., :1, :6]), torch.ones_like(top[..., :1, :1])], -1)
    return torch.cat([top, mid, bot], -2)


_ADJ = {"so2": _adj_so2, "se2": _adj_se2, "sim2": _adj_sim2, "aff2": _adj_aff2,
        "so3": lambda X: X, "se3": _adj_se3, "sim3": _adj_sim3}  # so3: eq 110


def adjoint(g, X):
    f = _ADJ.get(g.key)
    return _adj_conj(g, X) if f is None else f(X)


def adjoint_apply(g, X, a):
    return _mv(adjoint(g, X), a)


def adjoint_transpose_apply(g, X, w):
    return _mv(adjoint(g, X).mT, w)


# ----------------------------------------------------------------------------------------------
# Jacobians
# ----------------------------------------------------------------------------------------------
def _phi(A):
    """phi(A) = sum A^n/(n+1)! = top-right block of matrix_exp([[A, I], [0, 0]])."""
    k = A.shape[-1]
    I = _eye(k, A)
    M = torch.cat([torch.cat([A, I], -1), torch.zeros_like(torch.cat([A, I], -1))], -2)
    return torch.linalg.matrix_exp(M)[..., :k, k:]


def _jl_so3(w):  # J = I + B W + C W^2
    W, W2, t2 = _so3_parts(w)
    return _eye(3, W) + _f(2, t2) * W + _f(3, t2) * W2


def _jl_inv_so3(w):  # J^-1 = I - W/2 + c W^2, c from eq 162
    W, W2, t2 = _so3_parts(w)
    return _eye(3, W) - 0.5 * W + _cot(t2) * W2


def _se2_parts(v):
    u, th = v[..., :2], v[..., 2]
    return u[..., 0], u[..., 1], th, th * th


def _jl_se2(v):
    # phi(ad_v), ad_v = [[th J, -J u], [0, 0]] -> [[A + th B J, (B + th C J)(-J u)], [0, 1]]
    u0, u1, th, t2 = _se2_parts(v)
    A, B, C = _f(1, t2), _f(2, t2), _f(3, t2)
    tc = th * C
    return _assemble(_rot2(A, th * B), torch.stack([tc * u0 + B * u1, tc * u1 - B * u0], -1))


def _jl_inv_se2(v):
    # [[Vi, -Vi w], [0, 1]], Vi = (A I + th B J)^-1 = (1 - t2 c) I - (th/2) J
    u0, u1, th, t2 = _se2_parts(v)
    B, C = _f(2, t2), _f(3, t2)
    Vi = _rot2(1 - t2 * _cot(t2), -0.5 * th)
    w = torch.stack([th * C * u0 + B * u1, th * C * u1 - B * u0], -1)
    return _assemble(Vi, -_mv(Vi, w))


def _se3_Q(u, w):
    """Barfoot's Q(u, w) (the left-Jacobian coupling block)."""
    W, W2, t2 = _so3_parts(w)
    U = _skew(u)
    C, D, F5 = _f(3, t2), _f(4, t2), _f(5, t2)
    E = 0.5 * (D - 3 * F5)  # (2t - 3 sin + t cos)/(2 t^5) = (f4 - 3 f5)/2
    WU, UW = W @ U, U @ W
    WUW = WU @ W
    return (0.5 * U + C * (WU + UW + WUW) + D * (W @ WU + UW @ W - 3 * WUW)
            + E * (WUW @ W + W @ WUW))


def _jl_se3(v):
    u, w = v[..., :3], v[..., 3:]
    J = _jl_so3(w)
    return torch.cat([torch.cat([J, _se3_Q(u, w)], -1), torch.cat([torch.zeros_like(J), J], -1)], -2)


def _jl_inv_se3(v):
    u, w = v[..., :3], v[..., 3:]
    Ji = _jl_inv_so3(w)
    Q = _se3_Q(u, w)
    return torch.cat([torch.cat([Ji, -Ji @ Q @ Ji], -1),
                      torch.cat([torch.zeros_like(Ji), Ji], -1)], -2)


_JL = {"so2": lambda v: torch.ones_like(v[..., None]), "se2": _jl_se2, "so3": _jl_so3,
       "se3": _jl_se3}
_JL_INV = {"so2": lambda v: torch.ones_like(v[..., None]), "se2": _jl_inv_se2,
           "so3": _jl_inv_so3, "se3": _jl_inv_se3}


def jl(g, v):
    f = _JL.get(g.key)
    return _phi(ad(g, v)) if f is None else f(v)


def jl_inv(g, v):
    f = _JL_INV.get(g.key)
    return torch.linalg.inv(_phi(ad(g, v))) if f is None else f(v)


def jr(g, v):
    return jl(g, -v)


def jr_inv(g, v):
    return jl_inv(g, -v)


_JAC = {"jl": jl, "jr": jr, "jl_inv": jl_inv, "jr_inv": jr_inv}


# ----------------------------------------------------------------------------------------------
# backward formulas (docs/api.md, "Backward formulas"), differentiable torch ops
# ----------------------------------------------------------------------------------------------
def exp_backward(g, v, X, gX):
    G = _consts(g, v.dtype, v.device)[0]
    gamma = torch.einsum("kab,...ab->...k", G, X.mT @ gX)
    return _mv(jr(g, v).mT, gamma)


def log_backward(g, X, v, gv):
    return inv(g, X).mT @ vee_star(g, _mv(jr_inv(g, v).mT, gv))


def inv_backward(g, Y, gY):
    return -Y.mT @ gY @ Y.mT


def compose_backward(g, X, Y, gZ):
    return (gZ @ Y.mT).sum_to_size(X.shape), (X.mT @ gZ).sum_to_size(Y.shape)


def _point_grads(X, p, ph, gq):
    gX = gq[..., :, None] * ph[..., None, :]
    gp = _mv(X.mT, gq)[..., :p.shape[-1]]
    return gX.sum_to_size(X.shape), gp.sum_to_size(p.shape)


def act_backward(g, X, p, gout):
    q, ph, euc = _hom(g, X, p)
    d = g.point_dim
    if euc:
        qd = q[..., d:]
        gq = torch.cat([gout / qd, -(gout * q[..., :d]).sum(-1, keepdim=True) / (qd * qd)], -1)
    else:
        gq = gout
    return _point_grads(X, p, ph, gq)


def act_jacobian_backward(g, X, p, gJ):
    G = _consts(g, X.dtype, X.device)[0]
    q, ph, euc = _hom(g, X, p)
    d = g.point_dim
    if euc:
        M = torch.einsum("kab,...b->...ak", G, q)
        qa, qd = q[..., :d], q[..., d]
        Ma, Md = M[..., :d, :], M[..., d, :]
        qd_ = qd[..., None, None]
        qg = (qa[..., :, None] * gJ).sum(-2)  # (..., k): qa^T gJ
        gM = torch.cat([gJ / qd_, -qg[..., None, :] / (qd_ * qd_)], -2)
        gqd = -(gJ * Ma).sum((-1, -2)) / qd ** 2 + 2 * (qg * Md).sum(-1) / qd ** 3
        gqa = -(gJ * Md[..., None, :]).sum(-1) / (qd * qd)[..., None]
        gq = torch.einsum("kab,...ak->...b", G, gM) + torch.cat([gqa, gqd[..., None]], -1)
    else:
        gq = torch.einsum("kab,...ak->...b", G, gJ)
    return _point_grads(X, p, ph, gq)


def _conj_grad(X, Y, A, W):
    """Gradient wrt X of <W, X A Y> with Y = X^-1: W Y^T A^T - M^T W Y^T, M = X A Y."""
    M = X @ A @ Y
    return W @ Y.mT @ A.mT - M.mT @ W @ Y.mT


def adjoint_backward(g, X, gA):
    G = _consts(g, X.dtype, X.device)[0]
    Y = inv(g, X)[..., None, :, :]
    W = vee_star(g, gA.mT)  # W_j = vee*(gA[:, j]), (..., k, n, n)
    return _conj_grad(X[..., None, :, :], Y, G, W).sum(-3)


def adjoint_apply_backward(g, X, a, gout):
    ga = _mv(adjoint(g, X).mT, gout)
    gX = _conj_grad(X, inv(g, X), hat(g, a), vee_star(g, gout))
    return gX.sum_to_size(X.shape), ga.sum_to_size(a.shape)


def adjoint_transpose_apply_backward(g, X, w, gout):
    gw = _mv(adjoint(g, X), gout)
    gX = _conj_grad(X, inv(g, X), hat(g, gout), vee_star(g, w))
    return gX.sum_to_size(X.shape), gw.sum_to_size(w.shape)


def jacobian_backward(g, v, gJ, kind):
    """Vector-Jacobian product of v -> jl/jr/jl_inv/jr_inv(v); differentiable when grad mode is on
    (as in a create_graph=True backward)."""
    f = _JAC[kind]
    create = torch.is_grad_enabled()
    with torch.enable_grad():
        x = v if (create and v.requires_grad) else v.detach().requires_grad_(True)
        J = f(g, x)
        if not J.requires_grad:  # constant Jacobian (SO2)
            return torch.zeros_like(v)
        (gv,) = torch.autograd.grad(J, x, gJ, create_graph=create, allow_unused=True)
    return torch.zeros_like(v) if gv is None else gv

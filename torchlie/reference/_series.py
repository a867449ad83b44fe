"""Taylor-series coefficients of the reference path, with the same names as the C++ kernels'
(csrc/core/series.h): trig(m, t2) = trig_m, expm_rem(m, lam) = expm_rem_m, vinv_coeff(t2), and
sim_coeffs(t2, lam) for the Sim(2)/Sim(3) translation map.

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

_EPS = {torch.float32: 2.0 ** -24, torch.float64: 2.0 ** -53}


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


_SERIES = {
    # trig_m(t2) = sum_j (-t2)^j/(2j+m)!: trig1 = sin/t (eq 154), trig2 = (1-cos)/t^2 (eq 156),
    # trig3 = (t-sin)/t^3 (eq 158), trig4 = (1/2 - trig2)/t^2 (eq 160), trig5 = (1/6 - trig3)/t^2.
    **{f"trig{m}": ("t2", [(-1) ** j / math.factorial(2 * j + m) for j in range(_NCOEF)])
       for m in range(1, 6)},
    # expm_rem_m(lam) = sum_i (-lam)^i/(i+m)!: expm_rem1 = (1-e^-l)/l (eq 164),
    # expm_rem2 = (e^-l - 1 + l)/l^2 (eq 166), expm_rem3 = (1/2 - expm_rem2)/l (eq 168).
    **{f"expm_rem{m}": ("lam", [(-1) ** i / math.factorial(i + m) for i in range(_NCOEF)])
       for m in range(1, 4)},
    # vinv(t2) = (1 - (t/2) cot(t/2))/t^2 = sum_{n>=1} (-1)^(n+1) B_2n t^(2n-2)/(2n)!  (eq 162;
    # the OCR'd first four terms 1/12, 1/720, 1/30240, 1/1209600 agree).  Radius t < 2 pi.
    "vinv": ("t2", [float((-1) ** (n + 1) * _B[2 * n] / math.factorial(2 * n))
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


def _fc(m, t2):  # closed forms of trig_m (t2 bounded away from 0)
    th = t2.sqrt()
    if m == 1:
        return th.sin() / th
    if m == 2:
        h = (0.5 * th).sin() / th  # 1 - cos = 2 sin^2(t/2): no cancellation
        return 2 * h * h
    return (1.0 / math.factorial(m - 2) - _fc(m - 2, t2)) / t2


def _gc(m, lam):  # closed forms of expm_rem_m (lam bounded away from 0)
    if m == 1:
        return -torch.expm1(-lam) / lam
    return (1.0 / math.factorial(m - 1) - _gc(m - 1, lam)) / lam


def trig(m, t2):
    return _taylor(f"trig{m}", t2, lambda x: _fc(m, x))


def expm_rem(m, lam):
    return _taylor(f"expm_rem{m}", lam, lambda x: _gc(m, x))


def vinv_coeff(t2):
    # (1 - (t/2)cot(t/2))/t^2 = (1 - f1/(2 f2))/t^2 (eq 125, 162); = 1/pi^2 at t = pi.
    return _taylor("vinv", t2, lambda x: (1 - _fc(1, x) / (2 * _fc(2, x))) / x)


def _series2d(lam, t2, c, nmax):
    # sum_{2j+i <= nmax} (-t2)^j (-lam)^i / (2j+i+c)!  (exact expansion of the Sim V integrals)
    acc = None
    for j in reversed(range(nmax // 2 + 1)):
        p = _horner(lam, [(-1) ** i / math.factorial(2 * j + i + c) for i in range(nmax - 2 * j + 1)])
        acc = p if acc is None else p - t2 * acc
    return acc


def sim_coeffs(t2, lam):
    """Coefficients of V = int_0^1 e^{-lam(1-s)} e^{s W} ds for Sim2/Sim3.

    Returns (X, X2, Y, Z): Sim3 V = X I + Y W + Z W^2 (eq 146-150); Sim2 V = X2 I + theta Y J
    (eq 65-67).  Exact identities: X = expm_rem1(lam), X2 = sum (-lam)^m (-t2)^j/(2j+m+1)!,
    Y = sum .../(2j+m+2)!, Z = sum .../(2j+m+3)!.  Both theta and lam small: 2-D series; else the
    note's alpha-blends (verified against matrix_exp, and algebraically equal to the closed forms
    Y = (lam (A - X) + t2 B)/(lam^2 + t2), Z = (X - A + lam B)/(lam^2 + t2)).
    """
    dt = _dt(t2.dtype)
    small = (t2 + lam * lam) < _LIMITS[dt]["r2"]
    ts = torch.where(small, t2, torch.zeros_like(t2))
    ls = torch.where(small, lam, torch.zeros_like(lam))
    r2 = torch.where(small, torch.ones_like(t2), t2 + lam * lam)
    A, B, C, D = (trig(m, t2) for m in (1, 2, 3, 4))
    X, beta, gamma = (expm_rem(m, lam) for m in (1, 2, 3))
    alpha = lam * lam / r2  # eq 64 / 143
    n = _N2D[dt]
    X2 = torch.where(small, _series2d(ls, ts, 1, n), alpha * X + (1 - alpha) * (A - lam * B))  # eq 65
    Y = torch.where(small, _series2d(ls, ts, 2, n), alpha * beta + (1 - alpha) * (B - lam * C))  # eq 66/147
    Z = torch.where(small, _series2d(ls, ts, 3, n), alpha * gamma + (1 - alpha) * (C - lam * D))  # eq 148
    return X, X2, Y, Z

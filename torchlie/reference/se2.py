"""SE(2), section 4 of the note: tangent (x, y, theta), elements [R t; 0 1]."""
from __future__ import annotations

import torch

from ._common import assemble, mv, rot2
from ._series import trig, vinv_coeff
from .so2 import log_angle


def exp(g, v):  # eq 50-53: V = [[A, -tB], [tB, A]], A = sin t/t, tB = (1-cos t)/t
    u, th = v[..., :2], v[..., 2]
    t2 = th * th
    V = rot2(trig(1, t2), th * trig(2, t2))
    return assemble(rot2(th.cos(), th.sin()), mv(V, u))


def log(g, X):  # u = V^-1 t, V^-1 = (t/2)cot(t/2) I - (t/2) J = (1 - t2 c) I - (t/2) J
    th = log_angle(X)
    t0, t1 = X[..., 0, 2], X[..., 1, 2]
    a, h = 1 - th * th * vinv_coeff(th * th), 0.5 * th
    return torch.stack([a * t0 + h * t1, a * t1 - h * t0, th], -1)


def inv(g, X):  # eq 48
    R, t = X[..., :2, :2], X[..., :2, 2]
    return assemble(R.mT, -mv(R.mT, t))


def adjoint(g, X):  # eq 55
    R, t = X[..., :2, :2], X[..., :2, 2]
    return assemble(R, torch.stack([t[..., 1], -t[..., 0]], -1))


def _parts(v):
    u, th = v[..., :2], v[..., 2]
    return u[..., 0], u[..., 1], th, th * th


def jl(g, v):
    # phi(ad_v), ad_v = [[th J, -J u], [0, 0]] -> [[A + th B J, (B + th C J)(-J u)], [0, 1]]
    u0, u1, th, t2 = _parts(v)
    A, B, C = trig(1, t2), trig(2, t2), trig(3, t2)
    tc = th * C
    return assemble(rot2(A, th * B), torch.stack([tc * u0 + B * u1, tc * u1 - B * u0], -1))


def jl_inv(g, v):
    # [[Vi, -Vi w], [0, 1]], Vi = (A I + th B J)^-1 = (1 - t2 c) I - (th/2) J
    u0, u1, th, t2 = _parts(v)
    B, C = trig(2, t2), trig(3, t2)
    Vi = rot2(1 - t2 * vinv_coeff(t2), -0.5 * th)
    w = torch.stack([th * C * u0 + B * u1, th * C * u1 - B * u0], -1)
    return assemble(Vi, -mv(Vi, w))

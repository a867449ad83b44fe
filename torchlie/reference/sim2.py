"""Sim(2), section 5 of the note: tangent (x, y, theta, lambda), elements [R t; 0 1/s], s = e^lambda."""
from __future__ import annotations

import torch

from ._common import assemble, mv, rot2
from ._generic import jl, jl_inv  # noqa: F401  (no closed form: phi(ad_v))
from ._series import sim_coeffs
from .so2 import log_angle


def exp(g, v):  # eq 59-68
    u, th, lam = v[..., :2], v[..., 2], v[..., 3]
    _, X2, Y, _ = sim_coeffs(th * th, lam)
    V = rot2(X2, th * Y)
    return assemble(rot2(th.cos(), th.sin()), mv(V, u), torch.exp(-lam))


def log(g, X):
    th = log_angle(X)
    lam = -torch.log(X[..., 2, 2])
    _, X2, Y, _ = sim_coeffs(th * th, lam)
    b = th * Y
    det = X2 * X2 + b * b  # |V| = |int e^{-lam(1-s)} e^{i s theta} ds|^2 > 0 on the principal range
    t0, t1 = X[..., 0, 2], X[..., 1, 2]
    return torch.stack([(X2 * t0 + b * t1) / det, (X2 * t1 - b * t0) / det, th, lam], -1)


def inv(g, X):  # eq 57
    R, t = X[..., :2, :2], X[..., :2, 2]
    s = 1 / X[..., 2, 2]
    return assemble(R.mT, -s[..., None] * mv(R.mT, t), s)


def adjoint(g, X):  # eq 70 (verified against conjugation)
    R, t, s = X[..., :2, :2], X[..., :2, 2], 1 / X[..., 2, 2]
    t0, t1 = t[..., 0], t[..., 1]
    top = s[..., None, None] * torch.cat(
        [R, torch.stack([t1, -t0, -t0, -t1], -1).unflatten(-1, (2, 2))], -1)
    z = torch.zeros_like(t0)
    o = torch.ones_like(t0)
    bot = torch.stack([z, z, o, z, z, z, z, o], -1).unflatten(-1, (2, 4))
    return torch.cat([top, bot], -2)

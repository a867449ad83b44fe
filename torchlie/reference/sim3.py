"""Sim(3), section 10 of the note: tangent (u, omega, lambda), elements [R t; 0 1/s],
s = e^lambda, alg(u, w, lambda) = [w_x u; 0 -lambda] (eq 151)."""
from __future__ import annotations

import torch

from ._common import assemble, eye, mv, skew
from ._generic import jl, jl_inv  # noqa: F401  (no closed form: phi(ad_v))
from ._series import sim_coeffs, trig
from .so3 import log_rotation, parts


def exp(g, v):  # eq 136-151
    u, w, lam = v[..., :3], v[..., 3:6], v[..., 6]
    W, W2, t2 = parts(w)
    I = eye(3, W)
    R = I + trig(1, t2) * W + trig(2, t2) * W2
    X, _, Y, Z = sim_coeffs(t2, lam[..., None, None])
    V = X * I + Y * W + Z * W2
    return assemble(R, mv(V, u), torch.exp(-lam))


def log(g, X):
    w = log_rotation(X[..., :3, :3])
    lam = -torch.log(X[..., 3, 3])
    W, W2, t2 = parts(w)
    Xc, _, Y, Z = sim_coeffs(t2, lam[..., None, None])
    V = Xc * eye(3, W) + Y * W + Z * W2
    u = torch.linalg.solve(V, X[..., :3, 3:])[..., 0]
    return torch.cat([u, w, lam[..., None]], -1)


def inv(g, X):  # eq 132
    R, t = X[..., :3, :3], X[..., :3, 3]
    s = 1 / X[..., 3, 3]
    return assemble(R.mT, -s[..., None] * mv(R.mT, t), s)


def adjoint(g, X):  # eq 153
    R, t, s = X[..., :3, :3], X[..., :3, 3], 1 / X[..., 3, 3]
    sc = s[..., None, None]
    z3, z1 = torch.zeros_like(R), torch.zeros_like(t)[..., None]
    top = torch.cat([sc * R, sc * (skew(t) @ R), -sc * t[..., None]], -1)
    mid = torch.cat([z3, R, z1], -1)
    bot = torch.cat([torch.zeros_like(top[..., :1, :6]), torch.ones_like(top[..., :1, :1])], -1)
    return torch.cat([top, mid, bot], -2)

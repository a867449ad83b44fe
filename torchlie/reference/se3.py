"""SE(3), section 9 of the note: tangent (u, omega) (translation first, eq 117-118), elements
[R t; 0 1]."""
from __future__ import annotations

import torch

from ._common import assemble, eye, mv, skew
from ._series import trig, vinv_coeff
from .so3 import jl as jl_so3
from .so3 import jl_inv as jl_inv_so3
from .so3 import log_rotation, parts


def exp(g, v):  # eq 123-124
    u, w = v[..., :3], v[..., 3:]
    W, W2, t2 = parts(w)
    I = eye(3, W)
    R = I + trig(1, t2) * W + trig(2, t2) * W2
    V = I + trig(2, t2) * W + trig(3, t2) * W2
    return assemble(R, mv(V, u))


def log(g, X):  # eq 125
    w = log_rotation(X[..., :3, :3])
    t = X[..., :3, 3]
    W, W2, t2 = parts(w)
    Vi = eye(3, W) - 0.5 * W + vinv_coeff(t2) * W2
    return torch.cat([mv(Vi, t), w], -1)


def inv(g, X):  # eq 114
    R, t = X[..., :3, :3], X[..., :3, 3]
    return assemble(R.mT, -mv(R.mT, t))


def adjoint(g, X):  # eq 127
    R, t = X[..., :3, :3], X[..., :3, 3]
    z = torch.zeros_like(R)
    return torch.cat([torch.cat([R, skew(t) @ R], -1), torch.cat([z, R], -1)], -2)


def q_block(u, w):
    """Barfoot's Q(u, w) (the left-Jacobian coupling block)."""
    W, W2, t2 = parts(w)
    U = skew(u)
    C, D, F5 = trig(3, t2), trig(4, t2), trig(5, t2)
    E = 0.5 * (D - 3 * F5)  # (2t - 3 sin + t cos)/(2 t^5) = (trig4 - 3 trig5)/2
    WU, UW = W @ U, U @ W
    WUW = WU @ W
    return (0.5 * U + C * (WU + UW + WUW) + D * (W @ WU + UW @ W - 3 * WUW)
            + E * (WUW @ W + W @ WUW))


def jl(g, v):
    u, w = v[..., :3], v[..., 3:]
    J = jl_so3(g, w)
    return torch.cat([torch.cat([J, q_block(u, w)], -1), torch.cat([torch.zeros_like(J), J], -1)], -2)


def jl_inv(g, v):
    u, w = v[..., :3], v[..., 3:]
    Ji = jl_inv_so3(g, w)
    Q = q_block(u, w)
    return torch.cat([torch.cat([Ji, -Ji @ Q @ Ji], -1),
                      torch.cat([torch.zeros_like(Ji), Ji], -1)], -2)

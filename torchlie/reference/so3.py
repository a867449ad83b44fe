"""SO(3), section 8 of the note: tangent omega (axis-angle), elements R."""
from __future__ import annotations

import torch

from ._common import eye, skew
from ._series import _TABLE, _dt, _horner, trig, vinv_coeff


def parts(w):
    W = skew(w)
    return W, W @ W, (w * w).sum(-1)[..., None, None]


def exp(g, w):  # eq 103
    W, W2, t2 = parts(w)
    return eye(3, W) + trig(1, t2) * W + trig(2, t2) * W2


def log_rotation(R):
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


def log(g, R):
    return log_rotation(R)


def inv(g, X):  # eq 93
    return X.mT


def adjoint(g, X):  # eq 110
    return X


def jl(g, w):  # J = I + B W + C W^2
    W, W2, t2 = parts(w)
    return eye(3, W) + trig(2, t2) * W + trig(3, t2) * W2


def jl_inv(g, w):  # J^-1 = I - W/2 + c W^2, c from eq 162
    W, W2, t2 = parts(w)
    return eye(3, W) - 0.5 * W + vinv_coeff(t2) * W2

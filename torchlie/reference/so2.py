"""SO(2), section 3 of the note: rotations of the plane, tangent theta."""
from __future__ import annotations

import torch

from ._common import rot2


def exp(g, v):  # eq 39
    th = v[..., 0]
    return rot2(th.cos(), th.sin())


def log_angle(X):
    return torch.atan2(X[..., 1, 0], X[..., 0, 0])  # in (-pi, pi]


def log(g, X):
    return log_angle(X)[..., None]


def inv(g, X):  # eq 37
    return X.mT


def adjoint(g, X):  # eq 44
    return torch.ones_like(X[..., :1, :1])


def jl(g, v):
    return torch.ones_like(v[..., None])


jl_inv = jl

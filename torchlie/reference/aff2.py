"""Aff(2), section 6 of the note: elements [A t; 0 1]; exp and log have no closed form (the
matrix exponential and the principal logarithm, _generic.py)."""
from __future__ import annotations

import torch

from ._common import assemble, inv2x2, mv
from ._generic import exp, jl, jl_inv, log  # noqa: F401


def inv(g, X):  # eq 72
    R, t = X[..., :2, :2], X[..., :2, 2]
    Ai = inv2x2(R)
    return assemble(Ai, -mv(Ai, t))


def adjoint(g, X):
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

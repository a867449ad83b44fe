"""Pure-PyTorch reference implementation of the torchlie math.

The same conventions and backward formulas as the C++ kernels; it serves devices other than the
CPU and higher-order gradients.  Everything here is plain torch ops: any device, any leading
batch shape (zero-size included), float32 / float64, differentiable by autograd to second order
with finite values and gradients everywhere, including exactly v = 0 and rotation angle pi.

Organised like the C++ kernels: one file per group (so2.py ... sim3.py) with its closed forms
(exp, log, inv, adjoint, jl, jl_inv), the generic forms from the generator table for the groups
without one (_generic.py), the Taylor coefficients (_series.py); the operations below are written
once for every group.  Equation numbers refer to Ethan Eade, *Lie Groups for Computer Vision*
(the note).  Where the OCR'd note and the definitions (exp = matrix exponential of hat(v),
Adj_X a = vee(X hat(a) X^-1), eq 17) disagree, the definitions win.
"""
from __future__ import annotations

import torch

from . import aff2, se2, se3, sim2, sim3, sl3, so2, so3
from ._common import ad, consts, hat, mv, vee, vee_star

__all__ = [
    "hat", "vee", "vee_star", "ad", "exp", "log", "inv", "compose", "act", "act_jacobian",
    "adjoint", "adjoint_apply", "adjoint_transpose_apply", "jl", "jr", "jl_inv", "jr_inv",
    "exp_backward", "log_backward", "inv_backward", "compose_backward", "act_backward",
    "act_jacobian_backward", "adjoint_backward", "adjoint_apply_backward",
    "adjoint_transpose_apply_backward", "jacobian_backward",
]

# each group's file, by the group's op-name key
_GROUP = {m.__name__.rsplit(".", 1)[-1]: m for m in (so2, se2, sim2, aff2, sl3, so3, se3, sim3)}


def exp(g, v):
    return _GROUP[g.key].exp(g, v)


def log(g, X):
    return _GROUP[g.key].log(g, X)


def inv(g, X):
    return _GROUP[g.key].inv(g, X)


def adjoint(g, X):
    return _GROUP[g.key].adjoint(g, X)


def jl(g, v):
    return _GROUP[g.key].jl(g, v)


def jl_inv(g, v):
    return _GROUP[g.key].jl_inv(g, v)


def compose(g, X, Y):
    return X @ Y


def _hom(g, X, p):
    """(q = X [p;1] or X p, the lifted point, euclidean?)"""
    d, n = g.point_dim, g.matrix_size
    if p.shape[-1] == d and d < n:
        ph = torch.cat([p, torch.ones_like(p[..., :1])], -1)
        return mv(X, ph), ph, True
    if p.shape[-1] == n:
        return mv(X, p), p, False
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
    G = consts(g, X.dtype, X.device)[0]
    q, _, euc = _hom(g, X, p)
    M = torch.einsum("kab,...b->...ak", G, q)
    if not euc:
        return M
    d = g.point_dim
    qd = q[..., d, None, None]
    return M[..., :d, :] / qd - q[..., :d, None] * M[..., d:, :] / (qd * qd)


def adjoint_apply(g, X, a):
    return mv(adjoint(g, X), a)


def adjoint_transpose_apply(g, X, w):
    return mv(adjoint(g, X).mT, w)


def jr(g, v):
    return jl(g, -v)


def jr_inv(g, v):
    return jl_inv(g, -v)


# The backward formulas (docs/api.md, "Backward formulas"), as differentiable torch ops: the
# reference path's autograd.Functions and torchlie::reference_backward (create_graph) use them.
def exp_backward(g, v, X, gX):
    G = consts(g, v.dtype, v.device)[0]
    gamma = torch.einsum("kab,...ab->...k", G, X.mT @ gX)
    return mv(jr(g, v).mT, gamma)


def log_backward(g, X, v, gv):
    return inv(g, X).mT @ vee_star(g, mv(jr_inv(g, v).mT, gv))


def inv_backward(g, Y, gY):
    return -Y.mT @ gY @ Y.mT


def compose_backward(g, X, Y, gZ):
    return (gZ @ Y.mT).sum_to_size(X.shape), (X.mT @ gZ).sum_to_size(Y.shape)


def _point_grads(X, p, ph, gq):
    gX = gq[..., :, None] * ph[..., None, :]
    gp = mv(X.mT, gq)[..., :p.shape[-1]]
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
    G = consts(g, X.dtype, X.device)[0]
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
    G = consts(g, X.dtype, X.device)[0]
    Y = inv(g, X)[..., None, :, :]
    W = vee_star(g, gA.mT)  # W_j = vee*(gA[:, j]), (..., k, n, n)
    return _conj_grad(X[..., None, :, :], Y, G, W).sum(-3)


def adjoint_apply_backward(g, X, a, gout):
    ga = mv(adjoint(g, X).mT, gout)
    gX = _conj_grad(X, inv(g, X), hat(g, a), vee_star(g, gout))
    return gX.sum_to_size(X.shape), ga.sum_to_size(a.shape)


def adjoint_transpose_apply_backward(g, X, w, gout):
    gw = mv(adjoint(g, X), gout)
    gX = _conj_grad(X, inv(g, X), hat(g, gout), vee_star(g, w))
    return gX.sum_to_size(X.shape), gw.sum_to_size(w.shape)


def jacobian_backward(g, v, gJ, kind):
    """Vector-Jacobian product of v -> jl/jr/jl_inv/jr_inv(v), by torch.func.vjp: differentiable
    by autograd (a create_graph=True backward) and by every torch.func transform it runs under."""
    f = {"jl": jl, "jr": jr, "jl_inv": jl_inv, "jr_inv": jr_inv}[kind]
    return torch.func.vjp(lambda x: f(g, x), v)[1](gJ)[0]

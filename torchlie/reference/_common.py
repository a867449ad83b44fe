"""Shared pieces of the reference path: the generator tables (hat, vee, vee_star, ad) and the
small matrix helpers every group's file uses."""
from __future__ import annotations

import torch

_CACHE = {}


def consts(g, dtype, device):
    """(G (k,n,n), <G_i,G_i> (k,), structure constants C (k,k,k): vee([G_i,G_j]) = C[i,j])."""
    key = (g.key, dtype, str(device))
    c = _CACHE.get(key)
    if c is None:
        # built outside any torch.func transform: a tensor made at a transform's level is wrapped
        # for that level and, cached, would outlive it
        with torch._C._DisableFuncTorch(), torch.no_grad():
            G = torch.tensor(g.generators, dtype=torch.float64)
            nrm = (G * G).sum((-1, -2))
            comm = G[:, None] @ G[None] - G[None] @ G[:, None]
            C = torch.einsum("ijab,mab->ijm", comm, G) / nrm
            c = tuple(t.to(dtype=dtype, device=device) for t in (G, nrm, C))
        _CACHE[key] = c
    return c


def hat(g, v):
    G = consts(g, v.dtype, v.device)[0]
    return torch.einsum("...k,kab->...ab", v, G)


def vee(g, M):
    G, nrm, _ = consts(g, M.dtype, M.device)
    return torch.einsum("...ab,kab->...k", M, G) / nrm


def vee_star(g, w):
    G, nrm, _ = consts(g, w.dtype, w.device)
    return torch.einsum("...k,kab->...ab", w / nrm, G)


def ad(g, v):
    """k x k matrix of w -> vee([hat v, hat w])."""
    C = consts(g, v.dtype, v.device)[2]
    return torch.einsum("...i,ijm->...mj", v, C)


def eye(n, like):
    return torch.eye(n, dtype=like.dtype, device=like.device).expand(*like.shape[:-2], n, n)


def skew(w):  # eq 98
    a, b, c = w.unbind(-1)
    z = torch.zeros_like(a)
    return torch.stack([z, -c, b, c, z, -a, -b, a, z], -1).unflatten(-1, (3, 3))


def rot2(c, s):  # [[c, -s], [s, c]]
    return torch.stack([c, -s, s, c], -1).unflatten(-1, (2, 2))


def assemble(R, t, corner=None):
    """[[R, t], [0, corner]] (corner defaults to 1)."""
    if corner is None:
        corner = torch.ones_like(t[..., 0])
    top = torch.cat([R, t[..., None]], -1)
    bot = torch.cat([torch.zeros_like(t)[..., None, :], corner[..., None, None]], -1)
    return torch.cat([top, bot], -2)


def mv(M, x):
    return (M @ x[..., None])[..., 0]


def inv2x2(A):
    a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    det = a * d - b * c
    return torch.stack([d, -b, -c, a], -1).unflatten(-1, (2, 2)) / det[..., None, None]


def inv3x3(X):  # adjugate / det: rows of X^-1 are c1 x c2, c2 x c0, c0 x c1 over det
    c0, c1, c2 = X[..., :, 0], X[..., :, 1], X[..., :, 2]
    adj = torch.stack([torch.linalg.cross(c1, c2), torch.linalg.cross(c2, c0),
                       torch.linalg.cross(c0, c1)], -2)
    det = (c0 * adj[..., 0, :]).sum(-1)
    return adj / det[..., None, None]

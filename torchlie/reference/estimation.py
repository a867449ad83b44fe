"""Estimation from point sets, in plain torch ops (any device, differentiable): the reference of
the fused CPU functions of csrc/estimation/estimation.cpp and their path when gradients are
required. The formulas are documented in torchlie/_estimation.py."""
from __future__ import annotations

import math

import torch


def hartley_scale(p):
    """Centroid m (..., 1, d) and scale s = sqrt(d) / mean_i |p_i - m| (...,) of points (..., P, d);
    NaN where the points coincide."""
    m = p.mean(-2, keepdim=True)
    c = p - m
    dist = torch.linalg.vector_norm(c, dim=-1).mean(-1)
    safe = torch.where(dist > 0, dist, torch.ones_like(dist))  # no 1/0 (nor its gradient)
    s = torch.where(dist > 0, math.sqrt(p.shape[-1]) / safe, torch.full_like(dist, float("nan")))
    return m, s


def hartley_normalize(p):
    """(T (..., d+1, d+1), T p (..., P, d)) with T = [[s I, -s m], [0, 1]]."""
    d = p.shape[-1]
    m, s = hartley_scale(p)
    pn = (p - m) * s[..., None, None]
    top = torch.cat([s[..., None, None] * torch.eye(d, dtype=p.dtype, device=p.device), -(s[..., None] * m[..., 0, :])[..., None]], -1)
    bottom = torch.cat([torch.zeros(p.shape[:-2] + (1, d), dtype=p.dtype, device=p.device),
                        torch.ones(p.shape[:-2] + (1, 1), dtype=p.dtype, device=p.device)], -1)
    T = torch.cat([top, bottom], -2)
    nan = torch.isnan(s)[..., None, None]
    return torch.where(nan, torch.full_like(T, float("nan")), T), pn


def _sim_inv(m, s):
    """[[I / s, m], [0, 1]]: the inverse of the normalising similarity (planar)."""
    B = s.shape
    one, zero = torch.ones_like(s), torch.zeros_like(s)
    return torch.stack([1 / s, zero, m[..., 0, 0], zero, 1 / s, m[..., 0, 1], zero, zero, one], -1).reshape(B + (3, 3))


def homography_dlt(src, dst, weight):
    """The normalised DLT homography (..., 3, 3) of det 1: h = vec(Hn) minimises
    sum_i w_i |A_i h|^2 over unit vectors, A_i the two DLT rows of the Hartley-normalised
    correspondence; H = T2^-1 Hn T1 with positive determinant, scaled to det 1."""
    finite = src.isfinite().all(-1).all(-1) & dst.isfinite().all(-1).all(-1) & weight.isfinite().all(-1)
    src = torch.where(finite[..., None, None], src, torch.zeros_like(src))
    dst = torch.where(finite[..., None, None], dst, torch.zeros_like(dst))
    T1, s_n = hartley_normalize(src)
    _, d_n = hartley_normalize(dst)
    x, y = s_n[..., 0], s_n[..., 1]
    u, v = d_n[..., 0], d_n[..., 1]
    o, z = torch.ones_like(x), torch.zeros_like(x)
    r1 = torch.stack([x, y, o, z, z, z, -u * x, -u * y, -u], -1)
    r2 = torch.stack([z, z, z, x, y, o, -v * x, -v * y, -v], -1)
    w = weight[..., None]
    M = (w * r1).transpose(-1, -2) @ r1 + (w * r2).transpose(-1, -2) @ r2   # (..., 9, 9)
    solvable = M.isfinite().all(-1).all(-1)   # not so where a point set has no spread
    eye = torch.eye(9, dtype=M.dtype, device=M.device)
    M = torch.where(solvable[..., None, None], M, eye)
    h = torch.linalg.eigh(M)[1][..., :, 0]
    # two correction steps with the residual M h - (h^T M h) h formed from the equations (as the
    # C++ kernel): the eigenvector to the accuracy of an SVD of the stacked equations
    sigma = 64 * torch.finfo(M.dtype).eps * M.diagonal(dim1=-2, dim2=-1).sum(-1)
    Ms = M + sigma[..., None, None] * eye
    for _ in range(2):
        g = ((w * r1).transpose(-1, -2) @ (r1 @ h[..., None]) + (w * r2).transpose(-1, -2) @ (r2 @ h[..., None]))[..., 0]
        rho = g - (h * g).sum(-1, keepdim=True) * h
        delta = -torch.linalg.solve(Ms, rho)
        h = h + delta - (h * delta).sum(-1, keepdim=True) * h
        h = h / torch.linalg.vector_norm(h, dim=-1, keepdim=True)
    Hn = h.reshape(h.shape[:-1] + (3, 3))
    m2, sc2 = hartley_scale(dst)
    H = _sim_inv(m2, sc2) @ Hn @ T1
    det = torch.linalg.det(H)
    ok = finite & solvable & (det != 0) & det.isfinite()
    safe = torch.where(ok, det, torch.ones_like(det))
    f = torch.sign(safe) / safe.abs().pow(1.0 / 3.0)
    H = H * f[..., None, None]
    return torch.where(ok[..., None, None], H, torch.full_like(H, float("nan")))


def solve_spd(A, b, damping):
    """(x = (A + diag(damping))^-1 b, info) by Cholesky of the lower triangle; x NaN where the
    matrix is not positive definite (info: the order of the first leading minor that is not, 0 if
    it is)."""
    A = A + torch.diag_embed(damping)
    L, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    Ls = torch.where(ok[..., None, None], L, torch.eye(A.shape[-1], dtype=A.dtype, device=A.device).expand_as(L))
    x = torch.cholesky_solve(b[..., None], Ls)[..., 0]
    ok = ok & damping.isfinite().all(-1)
    return torch.where(ok[..., None], x, torch.full_like(x, float("nan"))), info

"""The generic forms of the reference path, from the generator table alone, for the groups
without a closed form: exp as the matrix exponential of hat(v) (eq 3-4), log as the principal
matrix logarithm, the adjoint by conjugation (eq 17), jl = phi(ad_v)."""
from __future__ import annotations

import torch

from ._common import ad, consts, eye, hat, vee
from ._series import _EPS


def exp(g, v):
    return torch.linalg.matrix_exp(hat(g, v))


def log(g, X):
    return vee(g, _logm3(X))


def adjoint_by_conjugation(g, X, Xinv):
    """Adj[:, j] = vee(X G_j X^-1) (eq 17; SL3 eq 91 is exactly this)."""
    G = consts(g, X.dtype, X.device)[0]
    M = X[..., None, :, :] @ G @ Xinv[..., None, :, :]
    return vee(g, M).mT


def jl(g, v):
    return _phi(ad(g, v))


def jl_inv(g, v):
    return torch.linalg.inv(_phi(ad(g, v)))


def _no_principal_log(A):
    """True where the 3x3 A has an eigenvalue on the closed negative real axis (within rounding).

    Characteristic cubic p(x) = x^3 - tr x^2 + c2 x - det.  det <= 0: p(0) >= 0 > p(-inf), a root
    in (-inf, 0].  det > 0: p(0) < 0 so negative roots come in pairs; they exist iff the local
    maximum x_- = (tr - sqrt(tr^2 - 3 c2))/3 is negative with p(x_-) >= 0.
    """
    tr = A.diagonal(dim1=-2, dim2=-1).sum(-1)
    c2 = 0.5 * (tr * tr - (A * A.mT).sum((-1, -2)))
    det = torch.linalg.det(A)
    disc = tr * tr - 3 * c2
    xm = (tr - disc.clamp_min(0).sqrt()) / 3
    p = ((xm - tr) * xm + c2) * xm - det
    scale = xm.abs() ** 3 + (tr * xm * xm).abs() + (c2 * xm).abs() + det.abs()
    neg_pair = (disc >= 0) & (xm < 0) & (p >= -64 * _EPS[torch.float64] * scale)
    return (det <= 0) | neg_pair | ~torch.isfinite(det)


def _fro(M):
    return torch.linalg.matrix_norm(M)


def _sqrtm_db(A):
    """Principal square root by the determinant-scaled Denman-Beavers iteration."""
    I = eye(3, A)
    Y, Z = A, I
    for it in range(100):
        if it <= 6:  # determinant scaling only helps in the early, linear phase
            mu = ((torch.linalg.det(Y) * torch.linalg.det(Z)).abs() ** (-1.0 / 6))[..., None, None]
            Yn = 0.5 * (mu * Y + torch.linalg.inv(mu * Z))
            Zn = 0.5 * (mu * Z + torch.linalg.inv(mu * Y))
        else:
            Yn = 0.5 * (Y + torch.linalg.inv(Z))
            Zn = 0.5 * (Z + torch.linalg.inv(Y))
        step = _fro(Yn - Y) / _fro(Yn)
        Y, Z = Yn, Zn
        if it > 6 and not bool((step > 1e-9).any()):
            break  # quadratic convergence: one more step already happened at 1e-9 -> ~1e-18
    return 0.5 * (Y + torch.linalg.inv(Z))


def _logm3(X):
    """Principal log of 3x3 matrices by inverse scaling and squaring, in float64.

    Repeated Denman-Beavers square roots until ||A - I||_F <= 1/4, then the Gregory series
    log A = 2 atanh(Z), Z = (A - I)(A + I)^-1, ||Z|| <= 1/7: 11 odd terms give < 1e-19; times 2^k.
    NaN where no real principal log exists (the iteration would silently return a wrong real
    answer there).
    """
    A = X.to(torch.float64)
    I = eye(3, A)
    bad = _no_principal_log(A)
    A = torch.where(bad[..., None, None], I, A)
    k = torch.zeros(A.shape[:-2], dtype=A.dtype, device=A.device)
    for _ in range(200):
        need = _fro(A - I) > 0.25
        if not bool(need.any()):
            break
        A = torch.where(need[..., None, None], _sqrtm_db(A), A)
        k = k + need.to(A.dtype)
    Z = torch.linalg.solve(A + I, A - I, left=False)  # (A - I)(A + I)^-1
    Z2 = Z @ Z
    S = (1.0 / 23) * I
    for j in reversed(range(11)):
        S = (1.0 / (2 * j + 1)) * I + Z2 @ S
    L = (2 * torch.exp2(k))[..., None, None] * (Z @ S)
    L = torch.where(bad[..., None, None], torch.full_like(L, float("nan")), L)
    return L.to(X.dtype)


def _phi(A):
    """phi(A) = sum A^n/(n+1)! = top-right block of matrix_exp([[A, I], [0, 0]])."""
    k = A.shape[-1]
    I = eye(k, A)
    M = torch.cat([torch.cat([A, I], -1), torch.zeros_like(torch.cat([A, I], -1))], -2)
    return torch.linalg.matrix_exp(M)[..., :k, k:]

"""Estimation from point sets: torchlie.hartley_normalize, torchlie.SL3.dlt and torchlie.solve_spd.

Each against an independent reference (the normalised DLT by numpy's SVD of the stacked 2P x 9
equations, written here from Hartley-Zisserman's algorithm 4.2; torch.linalg.solve /
cholesky_ex) and its defining properties (zero mean and mean distance sqrt(d); exact recovery of
a homography from noise-free correspondences); the fused C++ path against the torch-op path
(torchlie.reference.estimation); gradients of the differentiable path; errors; NaN isolation.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchlie
from torchlie.reference import estimation as ref

F64, F32 = torch.float64, torch.float32
EPS32 = torch.finfo(F32).eps


def _homography_problems(B, P, noise, seed=0, dtype=F64):
    """Source points in a 640 x 480 image, a random homography near a camera motion, the mapped
    points with Gaussian noise of `noise` px; returns (src, dst, H det 1)."""
    g = torch.Generator().manual_seed(seed)
    src = torch.rand(B, P, 2, dtype=F64, generator=g) * torch.tensor([640.0, 480.0], dtype=F64)
    H = torch.eye(3, dtype=F64) + 0.1 * torch.randn(B, 3, 3, dtype=F64, generator=g)
    H[:, 2, :2] *= 1e-3
    H[:, :2, 2] *= 100
    H = H / torch.linalg.det(H).abs().pow(1 / 3)[:, None, None] * torch.linalg.det(H).sign()[:, None, None]
    q = torch.cat([src, torch.ones(B, P, 1, dtype=F64)], -1) @ H.mT
    dst = q[..., :2] / q[..., 2:] + noise * torch.randn(B, P, 2, dtype=F64, generator=g)
    return src.to(dtype), dst.to(dtype), H


def _svd_dlt(src, dst, w):
    """Hartley-Zisserman's normalised DLT (algorithm 4.2) by the SVD of the stacked equations
    sqrt(w_i) A_i, in numpy: the independent reference."""
    def normalise(p):
        m = p.mean(0)
        s = math.sqrt(2) / np.linalg.norm(p - m, axis=1).mean()
        return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1]]), (p - m) * s

    T1, sn = normalise(src)
    T2, dn = normalise(dst)
    rows = []
    for (x, y), (u, v), wi in zip(sn, dn, w):
        r = math.sqrt(wi)
        rows.append(r * np.array([x, y, 1, 0, 0, 0, -u * x, -u * y, -u]))
        rows.append(r * np.array([0, 0, 0, x, y, 1, -v * x, -v * y, -v]))
    Hn = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    H = np.linalg.inv(T2) @ Hn @ T1
    det = np.linalg.det(H)
    return H * np.sign(det) / abs(det) ** (1 / 3)


def _rel(a, b):  # per problem: max entry difference over the largest entry
    return ((a - b).abs().amax((-1, -2)) / b.abs().amax((-1, -2))).max().item()


# ------------------------------------------------------------------ SL3.dlt
def _equations_condition(src, dst):
    """sigma_1 / sigma_8 of each problem's stacked normalised DLT equations (numpy SVD)."""
    out = []
    for s, d in zip(src.numpy(), dst.numpy()):
        def normalise(p):
            m = p.mean(0)
            return (p - m) * math.sqrt(2) / np.linalg.norm(p - m, axis=1).mean()
        sn, dn = normalise(s), normalise(d)
        rows = [[x, y, 1, 0, 0, 0, -u * x, -u * y, -u] for (x, y), (u, v) in zip(sn, dn)]
        rows += [[0, 0, 0, x, y, 1, -v * x, -v * y, -v] for (x, y), (u, v) in zip(sn, dn)]
        sv = np.linalg.svd(np.array(rows), compute_uv=False)
        out.append(sv[0] / sv[7])
    return torch.tensor(out, dtype=F64)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("P", [4, 16, 64])
def test_dlt_recovers_a_homography_from_exact_correspondences(P, fused):
    src, dst, H = _homography_problems(64, P, noise=0.0, seed=P)
    est = torchlie.SL3.dlt(src, dst) if fused else ref.homography_dlt(src, dst, torch.ones(64, P, dtype=F64))
    # The accuracy of an SVD of the stacked equations, about eps kappa (kappa = sigma_1 / sigma_8
    # of the stacked normalised equations), carried to pixel coordinates by T2^-1 and T1: measured
    # at most 125 eps kappa (P = 4, 16, 64; kappa up to 2.6e4 for four points of which three are
    # nearly collinear: 4.8e-11 where the SVD of the stacked equations gets 7.7e-11, and the 9 x 9
    # normal matrix's eigenvector alone 2.3e-7), bound 512 eps kappa.
    err = (est - H).abs().amax((-1, -2)) / H.abs().amax((-1, -2))
    kappa = _equations_condition(src, dst)
    assert (err <= 512 * 2.2e-16 * kappa).all(), (err / (2.2e-16 * kappa)).max()
    # det 1 to rounding: measured |det - 1| <= 1.8e-15 (P = 4, 16, 64)
    torch.testing.assert_close(torch.linalg.det(est), torch.ones(64, dtype=F64), rtol=0, atol=1e-13)
    assert torchlie.SL3.is_valid(est).all()


@pytest.mark.parametrize("weighted", [False, True])
def test_dlt_matches_the_svd_of_the_stacked_equations(weighted):
    src, dst, _ = _homography_problems(48, 20, noise=1.0, seed=7)
    g = torch.Generator().manual_seed(1)
    w = torch.rand(48, 20, dtype=F64, generator=g) + 0.1 if weighted else torch.ones(48, 20, dtype=F64)
    est = torchlie.SL3.dlt(src, dst, w)
    expected = torch.stack([torch.from_numpy(_svd_dlt(s.numpy(), d.numpy(), wi.numpy()))
                            for s, d, wi in zip(src, dst, w)])
    # measured 1.2e-13 (unweighted) and 3.7e-13 (weighted): the fit's sensitivity to the rounding
    # of its inputs (numpy normalises in another order)
    assert _rel(est, expected) < 1e-11


@pytest.mark.parametrize("dtype", [F64, F32])
def test_dlt_fused_matches_the_torch_path(dtype):
    src, dst, _ = _homography_problems(40, 12, noise=0.5, seed=3, dtype=dtype)
    w = torch.rand(40, 12, dtype=dtype, generator=torch.Generator().manual_seed(2)) + 0.5
    fused = torchlie.SL3.dlt(src, dst, w)
    composed = ref.homography_dlt(src.double(), dst.double(), w.double())
    # float64 measured 4.6e-14; float32 operands are widened exactly and only the result is
    # rounded: measured 4.6e-8 (0.4 eps32)
    assert _rel(fused.double(), composed) < (1e-12 if dtype == F64 else 8 * EPS32)
    assert fused.dtype == dtype


def test_dlt_broadcasts_and_keeps_problems_apart():
    src, dst, _ = _homography_problems(6, 10, noise=0.5, seed=4)
    w = torch.ones(10, dtype=F64)
    est = torchlie.SL3.dlt(src.reshape(2, 3, 10, 2), dst.reshape(2, 3, 10, 2), w)
    assert est.shape == (2, 3, 3, 3)
    one_by_one = torch.stack([torchlie.SL3.dlt(src[i], dst[i]) for i in range(6)])
    assert torch.equal(est.reshape(6, 3, 3), one_by_one)
    bad = dst.clone()
    bad[2, 5, 0] = float("nan")
    out = torchlie.SL3.dlt(src, bad)
    assert out[2].isnan().all() and not out[torch.arange(6) != 2].isnan().any()
    assert torch.equal(out[torch.arange(6) != 2], one_by_one[torch.arange(6) != 2])


def test_dlt_of_coincident_points_is_nan():
    src = torch.ones(2, 5, 2, dtype=F64)
    dst = torch.rand(2, 5, 2, dtype=F64)
    assert torchlie.SL3.dlt(src, dst).isnan().all()
    assert ref.homography_dlt(src, dst, torch.ones(2, 5, dtype=F64)).isnan().all()


def test_dlt_gradients():
    src, dst, _ = _homography_problems(2, 6, noise=1.0, seed=5)
    src, dst = src / 100, dst / 100   # gradcheck's finite differences at unit scale
    w = torch.rand(2, 6, dtype=F64, generator=torch.Generator().manual_seed(0)) + 0.5
    args = tuple(t.clone().requires_grad_() for t in (src, dst, w))
    assert torch.autograd.gradcheck(torchlie.SL3.dlt, args)
    assert torch.autograd.gradgradcheck(torchlie.SL3.dlt, args)


def test_dlt_under_transforms_and_compile():
    src, dst, _ = _homography_problems(5, 8, noise=0.5, seed=6)
    H = torchlie.SL3.dlt(src, dst)
    # vmap takes the torch-op path: against the fused pass measured 2.1e-13 absolute, 1.6e-13
    # relative per entry (entries up to ~100)
    torch.testing.assert_close(torch.func.vmap(torchlie.SL3.dlt)(src, dst), H, rtol=1e-11, atol=1e-13)
    J = torch.func.jacrev(lambda s: torchlie.SL3.dlt(s, dst[0]))(src[0])
    d = torch.randn(8, 2, dtype=F64, generator=torch.Generator().manual_seed(1)) * 1e-6
    fd = (torchlie.SL3.dlt(src[0] + d, dst[0]) - torchlie.SL3.dlt(src[0] - d, dst[0])) / 2
    torch.testing.assert_close(torch.einsum("abpc,pc->ab", J, d), fd, rtol=1e-5, atol=1e-12)
    torch._dynamo.reset()
    compiled = torch.compile(torchlie.SL3.dlt, fullgraph=True)
    torch.testing.assert_close(compiled(src, dst), H, rtol=0, atol=0)


def test_dlt_errors():
    src, dst, _ = _homography_problems(2, 6, noise=0.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., P, 2\) with P >= 4"):
        torchlie.SL3.dlt(src[:, :3], dst[:, :3])
    with pytest.raises(ValueError, match="as many points"):
        torchlie.SL3.dlt(src, dst[:, :5])
    with pytest.raises(ValueError, match=r"shape \(\.\.\., P, 2\)"):
        torchlie.SL3.dlt(torch.zeros(2, 6, 3, dtype=F64), dst)
    with pytest.raises(TypeError):
        torchlie.SL3.dlt(src.long(), dst)
    with pytest.raises(TypeError, match="same dtype"):
        torchlie.SL3.dlt(src, dst.float())
    with pytest.raises(ValueError, match="weights"):
        torchlie.SL3.dlt(src, dst, torch.ones(5, dtype=F64))
    with pytest.raises(ValueError, match="broadcast"):
        torchlie.SL3.dlt(src, dst[:1].expand(3, 6, 2).contiguous())
    assert not hasattr(torchlie.SE3, "dlt")


# ------------------------------------------------------------------ hartley_normalize
@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("dtype", [F64, F32])
def test_hartley_normalize_properties(d, dtype):
    g = torch.Generator().manual_seed(d)
    p = (torch.randn(7, 30, d, dtype=F64, generator=g) * 50 + 300).to(dtype)
    T, pn = torchlie.hartley_normalize(p)
    assert T.shape == (7, d + 1, d + 1) and pn.shape == p.shape and T.dtype == dtype
    # bounds about 4x the measured worst over d = 1, 2, 3 (points ~ 300 +- 50, so T's translation
    # column ~ 8): float64 mean 2.5e-15, mean distance 4.4e-16, T p~ - pn 1.7e-15, against the torch
    # path T 5.3e-15 and pn 4.4e-15; float32 (exact widening, the outputs rounded) 1.1e-8, 1.4e-8,
    # 5.8e-7, 2.8e-7, 2.1e-7
    mean_tol, dist_tol, map_tol, ref_tol = (1e-14, 4e-15, 1e-14, 2e-14) if dtype == F64 else (5e-8, 6e-8, 2.4e-6, 1.2e-6)
    # the definition: zero centroid, mean distance sqrt(d), pn = T p~ (homogeneous)
    assert pn.double().mean(-2).abs().max() < mean_tol
    assert (pn.double().norm(dim=-1).mean(-1) - math.sqrt(d)).abs().max() < dist_tol
    ph = torch.cat([p.double(), torch.ones(7, 30, 1, dtype=F64)], -1)
    torch.testing.assert_close((ph @ T.double().mT)[..., :d], pn.double(), rtol=0, atol=map_tol)
    Tr, pr = ref.hartley_normalize(p.double())
    torch.testing.assert_close(T.double(), Tr, rtol=0, atol=ref_tol)
    torch.testing.assert_close(pn.double(), pr, rtol=0, atol=ref_tol)


def test_hartley_normalize_nan_and_errors():
    p = torch.rand(3, 5, 2, dtype=F64)
    p[1] = 2.0                    # coincident: no scale
    p[2, 3, 1] = float("inf")
    T, pn = torchlie.hartley_normalize(p)
    assert T[1:].isnan().all() and pn[1:].isnan().all() and not T[0].isnan().any()
    T2, pn2 = torchlie.hartley_normalize(p.requires_grad_())   # the torch-op path: the same NaNs
    assert T2[1:].isnan().all() and pn2[1:].isnan().all()
    torch.testing.assert_close(T2[0], T[0])
    with pytest.raises(ValueError, match=r"\(\.\.\., P, d\)"):
        torchlie.hartley_normalize(torch.zeros(4, dtype=F64))
    with pytest.raises(ValueError):
        torchlie.hartley_normalize(torch.zeros(2, 3, 9, dtype=F64))
    with pytest.raises(TypeError):
        torchlie.hartley_normalize(torch.zeros(2, 3, 2, dtype=torch.int64))
    assert torchlie.hartley_normalize(p.detach().half())[0].dtype == torch.float16


def test_hartley_normalize_gradients():
    p = torch.randn(2, 6, 2, dtype=F64, generator=torch.Generator().manual_seed(0)).requires_grad_()
    assert torch.autograd.gradcheck(torchlie.hartley_normalize, (p,))
    assert torch.autograd.gradgradcheck(torchlie.hartley_normalize, (p,))


# ------------------------------------------------------------------ solve_spd
def _spd(B, k, seed, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    M = torch.randn(B, k, 2 * k, dtype=F64, generator=g)
    return (M @ M.mT + 0.1 * torch.eye(k, dtype=F64)).to(dtype), torch.randn(B, k, dtype=F64, generator=g).to(dtype)


@pytest.mark.parametrize("k", [1, 2, 6, 8, 9, 16])
@pytest.mark.parametrize("dtype", [F64, F32])
def test_solve_spd_against_torch(k, dtype):
    A, b = _spd(33, k, k, dtype)
    x, info = torchlie.solve_spd(A, b)
    expected = torch.linalg.solve(A.double(), b.double())
    assert info.dtype == torch.int32 and (info == 0).all() and x.dtype == dtype
    cond = torch.linalg.cond(A.double())
    # backward-stable Cholesky: error <= c k eps cond; measured 1.9 k eps cond (float64), 0.47 (float32)
    err = ((x.double() - expected).norm(dim=-1) / expected.norm(dim=-1) / cond).max().item()
    assert err < 8 * k * (2.2e-16 if dtype == F64 else EPS32)
    xr, ir = ref.solve_spd(A, b, torch.zeros_like(b))
    assert torch.equal(ir, info)


@pytest.mark.parametrize("dtype", [F64, F32])
def test_solve_spd_damping_is_added_to_the_diagonal(dtype):
    A, b = _spd(21, 8, 4, dtype)
    g = torch.Generator().manual_seed(5)
    damping = (torch.rand(21, 8, dtype=F64, generator=g) * A.double().diagonal(dim1=-2, dim2=-1)).to(dtype)
    x, info = torchlie.solve_spd(A, b, damping)
    expected = torch.linalg.solve(A.double() + torch.diag_embed(damping.double()), b.double())
    assert (info == 0).all()
    # measured 4.2e-14 (float64); float32: exact widening, the solution rounded: 5.7e-8
    torch.testing.assert_close(x.double(), expected, rtol=(1e-12 if dtype == F64 else 8 * EPS32), atol=0)
    # a negative damping that makes the system indefinite: info and NaN as without damping
    bad = damping.clone()
    bad[3, 0] = -A[3, 0, 0] * 2
    x, info = torchlie.solve_spd(A, b, bad)
    assert info[3] == 1 and x[3].isnan().all() and (info[torch.arange(21) != 3] == 0).all()


def test_solve_spd_not_positive_definite_and_nan():
    A, b = _spd(4, 5, 0)
    A[1, 2, 2] = -100.0           # the third leading minor is not positive definite
    A[2, 0, 0] = float("nan")
    b[3, 1] = float("inf")
    x, info = torchlie.solve_spd(A, b)
    assert info.tolist()[:2] == [0, torch.linalg.cholesky_ex(A[1])[1].item()] and info[1] == 3
    assert info[2] != 0
    assert x[1:].isnan().all() and not x[0].isnan().any()
    torch.testing.assert_close(x[0], torch.linalg.solve(A[0], b[0]))


def test_solve_spd_broadcasts_gradients_errors():
    A, b = _spd(3, 4, 1)
    x, info = torchlie.solve_spd(A[0], b)         # one matrix, three right-hand sides
    torch.testing.assert_close(x, torch.linalg.solve(A[0], b.mT).mT)
    As, bs = A.clone().requires_grad_(), b.clone().requires_grad_()
    ds = torch.rand(3, 4, dtype=F64, generator=torch.Generator().manual_seed(2)).requires_grad_()
    sym = lambda A, b, d: torchlie.solve_spd((A + A.mT) / 2, b, d)[0]  # noqa: E731  (the gradient of a symmetric A)
    assert torch.autograd.gradcheck(sym, (As, bs, ds))
    assert torch.autograd.gradgradcheck(sym, (As, bs, ds))
    with pytest.raises(ValueError, match="damping"):
        torchlie.solve_spd(A, b, torch.zeros(3, 5, dtype=F64))
    with pytest.raises(ValueError, match="square"):
        torchlie.solve_spd(torch.zeros(2, 3, 4, dtype=F64), torch.zeros(2, 3, dtype=F64))
    with pytest.raises(ValueError, match="square"):
        torchlie.solve_spd(torch.zeros(17, 17, dtype=F64), torch.zeros(17, dtype=F64))
    with pytest.raises(ValueError, match="right-hand"):
        torchlie.solve_spd(A, torch.zeros(3, 5, dtype=F64))
    with pytest.raises(TypeError, match="same dtype"):
        torchlie.solve_spd(A, b.float())
    with pytest.raises(TypeError):
        torchlie.solve_spd(A.long(), b.long())


@pytest.mark.parametrize("k", [1, 6, 16])
@pytest.mark.parametrize("dtype", [F64, F32])
def test_solve_spd_fused_backward_matches_the_composed_gradient(k, dtype):
    """The first-order backward of CPU operands (torchlie::solve_spd_backward) against autograd of
    the composed formulas (cholesky_ex, cholesky_solve): one matrix broadcast against several
    right-hand sides, a problem that is not positive definite (zero gradients on both paths), a
    non-finite right-hand side and a non-finite output gradient (non-finite gradients on both)."""
    A, b = _spd(6, k, 7 + k)
    A[1] = -A[1]
    b[2, 0] = float("nan")
    damping = torch.rand(6, k, dtype=F64, generator=torch.Generator().manual_seed(k))
    gx = torch.randn(4, 6, k, dtype=F64, generator=torch.Generator().manual_seed(2 * k))
    gx[0, 5, -1] = float("inf")
    A, b, damping, gx = A.to(dtype), b.to(dtype), damping.to(dtype), gx.to(dtype)
    grads = []
    for solve in (torchlie.solve_spd, ref.solve_spd):
        args = [t.clone().requires_grad_() for t in (A, b.expand(4, 6, k), damping)]
        x, info = solve(*args)
        assert (info[..., 1] != 0).all() and (info[..., torch.arange(6) != 1] == 0).all()
        grads.append(torch.autograd.grad(x, args, gx))
        assert ("SolveSpd" in x.grad_fn.name()) == (solve is torchlie.solve_spd)
    # relative to each gradient's largest entry; measured over k = 1, 6, 16: float64 <= 1.0e-15,
    # float32 <= 4.5e-7 (the fused backward computes in double, the composed formulas in float32)
    tol = 4e-15 if dtype == F64 else 2e-6
    for fused, composed in zip(*grads):  # (a non-finite gradient: NaN here, NaN or Inf there)
        assert torch.equal(fused.isfinite(), composed.isfinite())
        a, b = fused.double().nan_to_num(0, 0, 0), composed.double().nan_to_num(0, 0, 0)
        assert ((a - b).abs().amax() / b.abs().amax()).item() <= tol
    gA, gb, gd = grads[0]
    assert (gA[1] == 0).all() and (gb[:, 1] == 0).all() and (gd[1] == 0).all()
    assert gA[2].isnan().all() and gb[0, 5].isnan().all()


def test_solve_spd_fused_backward_of_a_non_finite_damping_is_zero():
    A, b = _spd(3, 4, 3)
    damping = torch.ones(3, 4, dtype=F64)
    damping[0, 2] = float("inf")
    args = [t.clone().requires_grad_() for t in (A, b, damping)]
    x, info = torchlie.solve_spd(*args)
    gA, gb, gd = torch.autograd.grad(x, args, torch.ones_like(x))
    assert x[0].isnan().all() and not x[1:].isnan().any()
    assert (gA[0] == 0).all() and (gb[0] == 0).all() and (gd[0] == 0).all()
    assert gA[1:].isfinite().all() and gb[1:].abs().min() > 0


# ------------------------------------------------------------------ the registered ops themselves
_VALID = {
    "hartley_normalize": lambda: (torch.rand(3, 6, 2, dtype=F64),),
    "homography_dlt": lambda: (torch.rand(3, 6, 2, dtype=F64), torch.rand(3, 6, 2, dtype=F64),
                               torch.ones(3, 6, dtype=F64)),
    "solve_spd": lambda: (torch.eye(4, dtype=F64).expand(3, 4, 4).contiguous(), torch.ones(3, 4, dtype=F64),
                          torch.zeros(3, 4, dtype=F64)),
    "solve_spd_backward": lambda: (torch.eye(4, dtype=F64).expand(3, 4, 4).contiguous(), torch.zeros(3, 4, dtype=F64),
                                   torch.ones(3, 4, dtype=F64), torch.ones(3, 4, dtype=F64)),
}


@pytest.mark.parametrize("device", ["cpu", "meta"])
@pytest.mark.parametrize("name", sorted(_VALID))
def test_registered_functions_validate_every_operand(name, device):
    fn = getattr(torch.ops.torchlie, name).default
    args = tuple(a.to(device) for a in _VALID[name]())
    fn(*args)
    for i, t in enumerate(args):
        variants = [t[:2], torch.cat([t, t]), t.to(torch.int64), t.new_tensor(1.0), t.to(torch.float16)]
        if t.dim() >= 2:
            variants.append(t[..., :-1])
        if len(args) > 1:
            variants.append(t.to(F32))
        for bad in variants:
            if name == "hartley_normalize" and bad.dim() >= 2 and bad.dtype == F64:
                continue   # any batch or point count is a valid point set
            with pytest.raises((ValueError, TypeError)):
                fn(*(args[:i] + (bad,) + args[i + 1:]))

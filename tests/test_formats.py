"""Conversions (torchlie/_formats.py): quaternions, (R, t), lietorch / PyPose vectors, (x, y, theta),
complex numbers, the [sR t; 0 1] similarity convention; between / local / plus / tangent_grad.

References are independent of the implementation: scipy.spatial.transform.Rotation, kornia's
quaternion conversions and Se3, matrix_exp of the note's generators (conftest.exp_ref), and the
defining point actions."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from conftest import DIMS, GROUP_NAMES, exp_ref, random_points, random_tangents

import torchlie

Rotation = pytest.importorskip("scipy.spatial.transform").Rotation

SO3, SE3, SE2, SO2, Sim3 = torchlie.SO3, torchlie.SE3, torchlie.SE2, torchlie.SO2, torchlie.Sim3
F64 = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _axis(seed=0):
    a = torch.randn(3, generator=_gen(seed), dtype=F64)
    return a / a.norm()


def _R(theta, seed=0):
    return exp_ref("SO3", theta * _axis(seed))


ANGLES = [0.0, 1e-8, 1.0, math.pi - 1e-9, math.pi]


def _close_up_to_sign(a, b, atol):
    d = torch.minimum((a - b).abs().amax(-1), (a + b).abs().amax(-1))
    return bool((d <= atol).all())


# ================================================================================ SO3 quaternions
@pytest.mark.parametrize("theta", ANGLES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quaternion_round_trip(theta, seed):
    R = _R(theta, seed)
    q = SO3.to_quaternion(R)
    half = theta / 2
    expected = torch.cat((math.sin(half) * _axis(seed), torch.tensor([math.cos(half)], dtype=F64)))
    assert _close_up_to_sign(q, expected, 1e-12)
    assert q[3] >= 0
    assert abs(float(q.norm()) - 1) < 1e-14
    assert (SO3.from_quaternion(q) - R).abs().max() < 1e-14


@pytest.mark.parametrize("theta", ANGLES)
def test_quaternion_axis_aligned_at_every_angle(theta):
    # the Shepperd branches: each coordinate axis (x, y, z largest) and the trace branch
    for i in range(3):
        axis = torch.zeros(3, dtype=F64)
        axis[i] = 1
        R = exp_ref("SO3", theta * axis)
        q = SO3.to_quaternion(R)
        e = torch.zeros(4, dtype=F64)
        e[i], e[3] = math.sin(theta / 2), math.cos(theta / 2)
        assert _close_up_to_sign(q, e, 1e-15)
        assert (SO3.from_quaternion(q) - R).abs().max() < 1e-15


def test_quaternion_against_scipy():
    q = torch.randn(200, 4, generator=_gen(3), dtype=F64)
    R = SO3.from_quaternion(q)
    R_sp = torch.from_numpy(Rotation.from_quat(q.numpy()).as_matrix())
    assert (R - R_sp).abs().max() < 1e-14
    q_ours = SO3.to_quaternion(R)
    q_sp = torch.from_numpy(Rotation.from_matrix(R.numpy()).as_quat())
    assert _close_up_to_sign(q_ours, q_sp, 1e-14)
    assert bool((q_ours[:, 3] >= 0).all())
    qn = q / q.norm(dim=-1, keepdim=True)
    assert _close_up_to_sign(q_ours, qn, 1e-14)


def test_quaternion_wxyz_order():
    q = torch.randn(7, 4, generator=_gen(4), dtype=F64)
    q_wxyz = torch.cat((q[:, 3:], q[:, :3]), -1)
    R = SO3.from_quaternion(q)
    assert torch.equal(SO3.from_quaternion(q_wxyz, order="wxyz"), R)
    a, b = SO3.to_quaternion(R), SO3.to_quaternion(R, order="wxyz")
    assert torch.equal(b, torch.cat((a[:, 3:], a[:, :3]), -1))
    assert bool((b[:, 0] >= 0).all())


def test_quaternion_batched_and_float32():
    q = torch.randn(2, 3, 5, 4, generator=_gen(5))
    R = SO3.from_quaternion(q)
    assert R.shape == (2, 3, 5, 3, 3) and R.dtype == torch.float32
    assert bool(SO3.is_valid(R).all())
    q2 = SO3.to_quaternion(R)
    assert q2.shape == (2, 3, 5, 4) and q2.dtype == torch.float32
    assert _close_up_to_sign(q2, q / q.norm(dim=-1, keepdim=True), 1e-6)


def test_from_quaternion_gradcheck_and_normalisation_gradient():
    q = torch.randn(4, 4, generator=_gen(6), dtype=F64) * 2
    q.requires_grad_(True)
    assert torch.autograd.gradcheck(SO3.from_quaternion, (q,))
    assert torch.autograd.gradgradcheck(SO3.from_quaternion, (q,))
    # R depends on q / |q| only: the gradient is orthogonal to q and scales as 1 / |q|
    W = torch.randn(4, 3, 3, generator=_gen(7), dtype=F64)
    (g,) = torch.autograd.grad((SO3.from_quaternion(q) * W).sum(), q)
    assert (g * q).sum(-1).abs().max() < 1e-12
    q3 = (3 * q).detach().requires_grad_(True)
    (g3,) = torch.autograd.grad((SO3.from_quaternion(q3) * W).sum(), q3)
    assert (3 * g3 - g).abs().max() < 1e-12


@pytest.mark.parametrize("theta", [0.0, 1e-8, 0.5, 2.0, math.pi - 1e-3, 3.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_to_quaternion_gradcheck_along_group(theta, seed):
    R0 = _R(theta, seed)

    def f(d):
        return SO3.to_quaternion(exp_ref("SO3", d) @ R0)

    d = torch.zeros(3, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (d,))
    # away from the branch boundaries, second order too
    assert torch.autograd.gradgradcheck(f, (d,))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_to_quaternion_gradient_at_pi(seed):
    # at theta = pi, w = 0: q and -q are both canonical and the map has a sign jump. The gradient
    # is finite and is the derivative of the continuous branch through q(0).
    R0 = _R(math.pi, seed)

    def f(d):
        return SO3.to_quaternion(exp_ref("SO3", d) @ R0)

    d = torch.zeros(3, dtype=F64)
    J = torch.autograd.functional.jacobian(f, d)
    assert bool(torch.isfinite(J).all())
    q0 = f(d)
    h = 1e-6
    cols = []
    for i in range(3):
        e = torch.zeros(3, dtype=F64)
        e[i] = h
        qp, qm = f(e), f(-e)
        qp = qp if (qp @ q0) > 0 else -qp
        qm = qm if (qm @ q0) > 0 else -qm
        cols.append((qp - qm) / (2 * h))
    assert (J - torch.stack(cols, -1)).abs().max() < 1e-8


def test_to_quaternion_gradient_finite_everywhere():
    # a batch that visits every branch, both signs and the angles 0 and pi
    R = torch.stack([_R(t, s) for t in ANGLES for s in range(4)]
                    + [exp_ref("SO3", math.pi * torch.eye(3, dtype=F64)[i]) for i in range(3)])
    R.requires_grad_(True)
    q = SO3.to_quaternion(R)
    (g,) = torch.autograd.grad((q * torch.randn(q.shape, generator=_gen(8), dtype=F64)).sum(), R)
    assert bool(torch.isfinite(g).all())


# kornia's conversions (wxyz order). Tolerances: kornia's eps (1e-8) only floors a square root's
# radicand, and for a rotation matrix the radicand its branch takes is >= 1, so in float64 kornia is
# accurate to rounding; measured against torchlie: 1.1e-15 for the matrices, 5.6e-16 for the
# quaternions (up to sign). Compared at 1e-14 (float64) and 2e-6 (float32, measured 6e-7).
def _kornia_quaternion_batch(dtype):
    q = torch.randn(500, 4, generator=_gen(40), dtype=F64)
    special = torch.tensor([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0],
                            [1e-9, 1, 0, 0], [1, 1, 1, 1], [0, 1, -1, 0]], dtype=F64)
    return torch.cat((q, special)).to(dtype)


@pytest.mark.parametrize("dtype,tol", [(F64, 1e-14), (torch.float32, 2e-6)])
def test_from_quaternion_against_kornia(dtype, tol):
    from kornia.geometry.conversions import quaternion_to_rotation_matrix

    q = _kornia_quaternion_batch(dtype)                   # (w, x, y, z), not normalised
    R = SO3.from_quaternion(q, order="wxyz")
    assert R.dtype == dtype
    assert (R - quaternion_to_rotation_matrix(q)).abs().max() < tol
    assert (SO3.from_quaternion(-q, order="wxyz") - R).abs().max() < tol   # q ~ -q


@pytest.mark.parametrize("dtype,tol", [(F64, 1e-14), (torch.float32, 2e-6)])
def test_to_quaternion_against_kornia(dtype, tol):
    from kornia.geometry.conversions import rotation_matrix_to_quaternion

    # every Shepperd branch: random rotations, angles near and at pi, half turns about the axes
    R = torch.cat((SO3.random(500, generator=_gen(41), dtype=F64),
                   torch.stack([_R(t, s) for t in ANGLES for s in range(4)]),
                   torch.stack([exp_ref("SO3", math.pi * torch.eye(3, dtype=F64)[i]) for i in range(3)]))).to(dtype)
    ours = SO3.to_quaternion(R, order="wxyz")
    theirs = rotation_matrix_to_quaternion(R)
    assert bool((ours[:, 0] >= 0).all())
    assert bool((theirs[:, 0] < 0).any())                # kornia does not fix the sign: compare up to it
    assert _close_up_to_sign(ours, theirs, tol)


def test_quaternion_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        SO3.from_quaternion(torch.zeros(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        SO3.to_quaternion(torch.zeros(4, 4))
    with pytest.raises(TypeError, match="floating-point"):
        SO3.from_quaternion(torch.zeros(4, dtype=torch.int64))
    with pytest.raises(TypeError, match="floating-point"):
        SO3.to_quaternion(torch.zeros(3, 3, dtype=torch.int32))
    with pytest.raises(ValueError, match="order"):
        SO3.from_quaternion(torch.ones(4), order="xyz")
    with pytest.raises(ValueError, match="order"):
        SO3.to_quaternion(torch.eye(3), order="zyxw")


def test_format_functions_only_on_their_groups():
    assert not hasattr(torchlie.SE3, "from_quaternion")
    assert not hasattr(torchlie.SO3, "from_vec7")
    assert not hasattr(torchlie.Sim2, "from_vec8") and not hasattr(torchlie.SE3, "from_srt")
    assert not hasattr(torchlie.Aff2, "align") and not hasattr(torchlie.SL3, "align")
    for G in torchlie.ALL_GROUPS:
        for name in ("between", "local", "plus", "tangent_grad"):
            assert callable(getattr(G, name))


# ================================================================================ SE3
def test_se3_rt_round_trip_and_broadcast():
    X = SE3.random(5, generator=_gen(9), dtype=F64)
    R, t = SE3.to_rt(X)
    assert R.shape == (5, 3, 3) and t.shape == (5, 3)
    assert torch.equal(SE3.from_rt(R, t), X)
    t2 = torch.randn(2, 1, 3, generator=_gen(10), dtype=F64)
    Y = SE3.from_rt(R, t2)
    assert Y.shape == (2, 5, 4, 4)
    assert torch.equal(Y[1, 3, :3, :3], R[3]) and torch.equal(Y[1, 3, :3, 3], t2[1, 0])
    assert bool(SE3.is_valid(Y).all())


def test_se3_vec7_against_scipy_and_action():
    v = torch.randn(6, 7, generator=_gen(11), dtype=F64)
    X = SE3.from_vec7(v)
    R_sp = torch.from_numpy(Rotation.from_quat(v[:, 3:].numpy()).as_matrix())
    p = random_points("SE3", 6)
    expected = torch.einsum("bij,bj->bi", R_sp, p) + v[:, :3]
    assert (SE3.act(X, p) - expected).abs().max() < 1e-13
    w = SE3.to_vec7(X)
    assert torch.equal(w[:, :3], v[:, :3])
    assert _close_up_to_sign(w[:, 3:], v[:, 3:] / v[:, 3:].norm(dim=-1, keepdim=True), 1e-14)
    assert bool((w[:, 6] >= 0).all())
    assert (SE3.from_vec7(w) - X).abs().max() < 1e-14


def test_se3_vec7_and_rt_against_kornia_se3():
    from kornia.geometry.liegroup import Se3, So3
    from kornia.geometry.quaternion import Quaternion

    # Se3.matrix() builds [R(q) t; 0 1] from kornia's own quaternion_to_rotation_matrix (wxyz)
    v = torch.randn(40, 7, generator=_gen(42), dtype=F64)          # (t, qx, qy, qz, qw)
    q_wxyz = torch.cat((v[:, 6:], v[:, 3:6]), -1)
    X = SE3.from_vec7(v)
    assert (Se3(Quaternion(q_wxyz), v[:, :3]).matrix().detach() - X).abs().max() < 1e-14
    assert (Se3.from_qxyz(torch.cat((q_wxyz, v[:, :3]), -1)).matrix().detach() - X).abs().max() < 1e-14
    R = SO3.random(40, generator=_gen(43), dtype=F64)
    t = torch.randn(40, 3, generator=_gen(44), dtype=F64)
    assert (Se3(So3.from_matrix(R), t).matrix().detach() - SE3.from_rt(R, t)).abs().max() < 1e-14
    # and back: kornia's Se3.from_matrix against to_vec7 (its quaternion up to sign)
    k = Se3.from_matrix(X)
    w = SE3.to_vec7(X)
    assert (k.t.detach() - w[:, :3]).abs().max() < 1e-14
    assert _close_up_to_sign(torch.cat((w[:, 6:], w[:, 3:6]), -1), k.r.q.data.detach(), 1e-14)


def test_se3_formats_gradcheck():
    v = torch.randn(3, 7, generator=_gen(12), dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(SE3.from_vec7, (v,))
    R = SO3.random(3, generator=_gen(13), dtype=F64).requires_grad_(True)
    t = torch.randn(3, generator=_gen(14), dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(SE3.from_rt, (R, t))
    X = SE3.from_vec7(v).detach()

    def f(d):
        return SE3.to_vec7(exp_ref("SE3", d) @ X)

    assert torch.autograd.gradcheck(f, (torch.zeros(6, dtype=F64, requires_grad=True),))


def test_se3_format_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        SE3.from_vec7(torch.zeros(2, 8))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        SE3.to_vec7(torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        SE3.to_rt(torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        SE3.from_rt(torch.zeros(4, 4), torch.zeros(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        SE3.from_rt(torch.eye(3), torch.zeros(4))
    with pytest.raises(ValueError, match="broadcast"):
        SE3.from_rt(torch.eye(3).expand(2, 3, 3), torch.zeros(3, 3))
    with pytest.raises(TypeError, match="same dtype"):
        SE3.from_rt(torch.eye(3), torch.zeros(3, dtype=F64))
    with pytest.raises(TypeError, match="floating-point"):
        SE3.from_vec7(torch.zeros(7, dtype=torch.int64))


# ================================================================================ SE2 / SO2
def test_se2_xytheta():
    v = torch.randn(2, 5, 3, generator=_gen(15), dtype=F64)
    v[..., 2] = (2 * torch.rand(2, 5, generator=_gen(16), dtype=F64) - 1) * math.pi
    X = SE2.from_xytheta(v)
    assert X.shape == (2, 5, 3, 3) and bool(SE2.is_valid(X).all())
    assert (SE2.to_xytheta(X) - v).abs().max() < 1e-14
    p = random_points("SE2", 2, 5)
    c, s = torch.cos(v[..., 2]), torch.sin(v[..., 2])
    expected = torch.stack((c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]), -1) + v[..., :2]
    assert (SE2.act(X, p) - expected).abs().max() < 1e-14
    # the rotation part is exp of theta; the translation is (x, y) itself
    assert (X[..., :2, :2] - exp_ref("SO2", v[..., 2:])).abs().max() < 1e-14
    R, t = SE2.to_rt(X)
    assert torch.equal(SE2.from_rt(R, t), X)
    vg = v[0].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(SE2.from_xytheta, (vg,))
    assert torch.autograd.gradcheck(SE2.to_xytheta, (SE2.from_xytheta(vg).detach().requires_grad_(True),))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        SE2.from_xytheta(torch.zeros(2))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        SE2.to_xytheta(torch.zeros(2, 2))


def test_so2_complex():
    th = torch.linspace(-3.1, math.pi, 11, dtype=F64)
    R = exp_ref("SO2", th[:, None])
    z = SO2.to_complex(R)
    assert z.dtype == torch.complex128 and z.shape == (11,)
    assert (z - torch.exp(1j * th)).abs().max() < 1e-14
    assert (SO2.from_complex(z) - R).abs().max() < 1e-14
    assert torch.equal(SO2.from_complex(torch.view_as_real(z)), SO2.from_complex(z))
    # normalisation
    assert (SO2.from_complex(3 * z) - R).abs().max() < 1e-14
    assert SO2.to_complex(R.float()).dtype == torch.complex64
    zr = torch.randn(4, 2, generator=_gen(17), dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(SO2.from_complex, (zr,))
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        SO2.from_complex(torch.zeros(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 2, 2\)"):
        SO2.to_complex(torch.zeros(3, 3))
    with pytest.raises(TypeError, match="floating-point"):
        SO2.from_complex(torch.zeros(2, dtype=torch.int64))


# ================================================================================ Sim3
def _srt(name, batch, seed):
    d = DIMS[name][2]
    s = torch.exp(0.7 * torch.randn(batch, generator=_gen(seed), dtype=F64))
    R = (SO3 if d == 3 else SO2).random(batch, generator=_gen(seed + 1), dtype=F64)
    t = torch.randn(batch, d, generator=_gen(seed + 2), dtype=F64)
    return s, R, t


@pytest.mark.parametrize("name", ["Sim2", "Sim3"])
def test_sim_srt_action(name):
    G = getattr(torchlie, name)
    d = DIMS[name][2]
    s, R, t = _srt(name, 8, 20)
    X = G.from_srt(s, R, t)
    assert bool(G.is_valid(X).all())
    p = random_points(name, 8)
    expected = s[:, None] * torch.einsum("bij,bj->bi", R, p) + t
    assert (G.act(X, p) - expected).abs().max() < 1e-13
    # the matrix is [sR t; 0 1] / s
    M = torch.zeros(8, d + 1, d + 1, dtype=F64)
    M[:, :d, :d], M[:, :d, d], M[:, d, d] = s[:, None, None] * R, t, 1
    assert (X - M / s[:, None, None]).abs().max() < 1e-14
    s2, R2, t2 = G.to_srt(X)
    assert (s2 - s).abs().max() < 1e-14 and torch.equal(R2, R) and (t2 - t).abs().max() < 1e-14


@pytest.mark.parametrize("name", ["Sim2", "Sim3"])
def test_sim_srt_is_a_homomorphism(name):
    G = getattr(torchlie, name)
    s1, R1, t1 = _srt(name, 6, 30)
    s2, R2, t2 = _srt(name, 6, 40)
    # (s1 R1 . + t1) o (s2 R2 . + t2) = s1 s2 R1 R2 . + s1 R1 t2 + t1
    s12, R12 = s1 * s2, R1 @ R2
    t12 = s1[:, None] * torch.einsum("bij,bj->bi", R1, t2) + t1
    XY = G.compose(G.from_srt(s1, R1, t1), G.from_srt(s2, R2, t2))
    assert (XY - G.from_srt(s12, R12, t12)).abs().max() < 1e-13


@pytest.mark.parametrize("name", ["Sim2", "Sim3"])
def test_sim_srt_broadcast_and_gradcheck(name):
    G = getattr(torchlie, name)
    d = DIMS[name][2]
    s, R, t = _srt(name, 3, 50)
    X = G.from_srt(torch.tensor(2.0, dtype=F64), R, t)
    assert X.shape == (3, d + 1, d + 1) and torch.allclose(G.to_srt(X)[0], torch.full((3,), 2.0, dtype=F64))
    assert torch.equal(G.from_srt(2.0, R, t), X)
    Y = G.from_srt(s[:, None], R[None], t[None])
    assert Y.shape == (3, 3, d + 1, d + 1)
    args = tuple(a.clone().requires_grad_(True) for a in (s, R, t))
    assert torch.autograd.gradcheck(G.from_srt, args)
    Xg = G.from_srt(s, R, t).requires_grad_(True)
    assert torch.autograd.gradcheck(G.to_srt, (Xg,))
    with pytest.raises(ValueError, match=rf"\(\.\.\., {d}, {d}\)"):
        G.from_srt(s, torch.zeros(3, d + 1, d + 1, dtype=F64), t)
    with pytest.raises(ValueError, match="broadcast"):
        G.from_srt(s[:2], R, t)
    with pytest.raises(TypeError, match="floating-point"):
        G.from_srt(torch.tensor(1), R, t)


def test_sim3_vec8():
    v = torch.randn(5, 8, generator=_gen(60), dtype=F64)
    v[:, 7] = torch.exp(0.5 * v[:, 7])
    X = Sim3.from_vec8(v)
    R_sp = torch.from_numpy(Rotation.from_quat(v[:, 3:7].numpy()).as_matrix())
    p = random_points("Sim3", 5)
    expected = v[:, 7:] * torch.einsum("bij,bj->bi", R_sp, p) + v[:, :3]
    assert (Sim3.act(X, p) - expected).abs().max() < 1e-13
    w = Sim3.to_vec8(X)
    assert (w[:, :3] - v[:, :3]).abs().max() < 1e-14 and (w[:, 7] - v[:, 7]).abs().max() < 1e-14
    assert _close_up_to_sign(w[:, 3:7], v[:, 3:7] / v[:, 3:7].norm(dim=-1, keepdim=True), 1e-14)
    assert (Sim3.from_vec8(w) - X).abs().max() < 1e-14
    s, R, t = Sim3.to_srt(X)
    assert (Sim3.from_srt(s, R, t) - X).abs().max() < 1e-15
    vg = v.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(Sim3.from_vec8, (vg,))
    with pytest.raises(ValueError, match=r"\(\.\.\., 8\)"):
        Sim3.from_vec8(torch.zeros(7))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        Sim3.to_srt(torch.zeros(3, 3))
    with pytest.raises(TypeError, match="floating-point"):
        Sim3.from_srt(torch.tensor(1), torch.eye(3), torch.zeros(3))


# ================================================================================ every group
def _elements(name, *batch, seed=0):
    return exp_ref(name, random_tangents(name, *batch, seed=seed))


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_between_local_plus(name):
    G = getattr(torchlie, name)
    X, Y = _elements(name, 4, seed=1), _elements(name, 4, seed=2)
    assert (G.between(X, Y) - torch.linalg.inv(X) @ Y).abs().max() < 1e-12
    assert (G.local(X, Y) - G.log(torch.linalg.inv(X) @ Y)).abs().max() < 1e-12
    d = 0.1 * random_tangents(name, 4, seed=3)
    Ex = exp_ref(name, d)
    assert (G.plus(X, d) - X @ Ex).abs().max() < 1e-12
    assert (G.plus(X, d, side="left") - Ex @ X).abs().max() < 1e-12
    assert torch.equal(G.plus(X, d, side="left"), G.retract(X, d))
    # local inverts the right plus; the left plus is the right plus of Adj_{X^-1} d
    assert (G.local(X, G.plus(X, d)) - d).abs().max() < 1e-12
    Ad_inv = G.adjoint(torch.linalg.inv(X))
    dr = torch.einsum("...ij,...j->...i", Ad_inv, d)
    assert (G.local(X, G.plus(X, d, side="left")) - dr).abs().max() < 1e-11
    assert (G.plus(X, d, side="left") - G.plus(X, dr)).abs().max() < 1e-11
    # batch broadcasting
    assert G.between(X[:, None], Y[None]).shape == (4, 4) + X.shape[-2:]
    assert G.plus(X[0], d).shape == X.shape
    with pytest.raises(ValueError, match="side"):
        G.plus(X, d, side="middle")


@pytest.mark.parametrize("name", GROUP_NAMES)
@pytest.mark.parametrize("side", ["left", "right"])
def test_tangent_grad_matches_autograd(name, side):
    G = getattr(torchlie, name)
    k, n, _ = DIMS[name]
    X = _elements(name, 3, seed=4)
    W1 = torch.randn(3, n, n, generator=_gen(70), dtype=F64)
    W2 = torch.randn(3, n, n, generator=_gen(71), dtype=F64)

    def L(M):
        return (W1 * M).sum() + (W2 * torch.sin(M)).sum() + (M @ M).pow(2).sum() * 0.1

    Xg = X.clone().requires_grad_(True)
    (gX,) = torch.autograd.grad(L(Xg), Xg)
    d = torch.zeros(3, k, dtype=F64, requires_grad=True)
    E = exp_ref(name, d)
    (gd,) = torch.autograd.grad(L(E @ X if side == "left" else X @ E), d)
    gamma = G.tangent_grad(X, gX, side=side)
    assert gamma.shape == (3, k)
    assert (gamma - gd).abs().max() < 1e-10 * max(1.0, float(gd.abs().max()))
    # float32 and broadcasting of the batch dimensions
    g32 = G.tangent_grad(X.float()[None], gX.float()[:, None], side=side)
    assert g32.shape == (3, 3, k) and g32.dtype == torch.float32
    # the float32 rounding of X and grad_X: at most 6.6e-7 (|d| / (|gamma| + 1)) measured over the groups
    assert torch.allclose(torch.diagonal(g32, dim1=0, dim2=1).T, gamma.float(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_tangent_grad_relation_and_errors(name):
    # right = Adj_X^T left (exp(d) X = X exp(Adj_{X^-1} d))
    G = getattr(torchlie, name)
    k, n, _ = DIMS[name]
    X = _elements(name, 2, seed=5)
    gX = torch.randn(2, n, n, generator=_gen(72), dtype=F64)
    left, right = G.tangent_grad(X, gX), G.tangent_grad(X, gX, side="right")
    assert (right - torch.einsum("...ji,...j->...i", G.adjoint(X), left)).abs().max() < 1e-10
    with pytest.raises(ValueError, match=rf"\(\.\.\., {n}, {n}\)"):
        G.tangent_grad(X, torch.zeros(n + 1, n + 1, dtype=F64))
    with pytest.raises(ValueError, match="side"):
        G.tangent_grad(X, gX, side="up")
    with pytest.raises(TypeError, match="floating-point"):
        G.tangent_grad(X, gX.to(torch.int64))


# ================================================================================ align
ALIGN_GROUPS = ["SO2", "SE2", "Sim2", "SO3", "SE3", "Sim3"]


def _umeyama_np(p, q, w, rotation_only, with_scale):
    """Closed-form weighted Umeyama (1991) in numpy, one problem: (R, t, s)."""
    w = w / w.sum()
    if rotation_only:
        mp = mq = np.zeros(p.shape[1])
    else:
        mp, mq = w @ p, w @ q
    pc, qc = p - mp, q - mq
    C = (qc * w[:, None]).T @ pc
    U, S, Vt = np.linalg.svd(C)
    D = np.ones(p.shape[1])
    D[-1] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R = U @ np.diag(D) @ Vt
    s = (S * D).sum() / (w @ (pc * pc).sum(1)) if with_scale else 1.0
    t = mq - s * R @ mp
    return R, t, s


def _align_case(name, batch, P, seed, noise=0.05):
    G = getattr(torchlie, name)
    d = DIMS[name][2]
    X = G.random(batch, generator=_gen(seed), dtype=F64)
    p = torch.randn(batch, P, d, generator=_gen(seed + 1), dtype=F64)
    q = G.act(X[:, None], p) + noise * torch.randn(batch, P, d, generator=_gen(seed + 2), dtype=F64)
    w = torch.rand(batch, P, generator=_gen(seed + 3), dtype=F64) + 0.1
    return G, X, p, q, w


@pytest.mark.parametrize("name", ALIGN_GROUPS)
def test_align_against_numpy_umeyama(name):
    G, X, p, q, w = _align_case(name, 5, 12, 80)
    Y = G.align(p, q, w)
    assert Y.shape == X.shape and bool(G.is_valid(Y).all())
    rot_only = name in ("SO2", "SO3")
    for b in range(5):
        R, t, s = _umeyama_np(p[b].numpy(), q[b].numpy(), w[b].numpy(), rot_only, name.startswith("Sim"))
        expected = s * (R @ p[b].numpy().T).T + t
        assert np.abs(G.act(Y[b], p[b]).numpy() - expected).max() < 1e-12
    # the minimiser: no nearby element does better
    cost = (w * ((G.act(Y[:, None], p) - q) ** 2).sum(-1)).sum(-1)
    for seed in range(5):
        d = 1e-3 * torch.randn(5, G.dof, generator=_gen(90 + seed), dtype=F64)
        Z = G.retract(Y, d)
        cz = (w * ((G.act(Z[:, None], p) - q) ** 2).sum(-1)).sum(-1)
        assert bool((cz >= cost - 1e-12).all())


@pytest.mark.parametrize("name", ALIGN_GROUPS)
def test_align_exact_and_unweighted(name):
    G, X, p, q, _ = _align_case(name, 3, 8, 100, noise=0.0)
    Y = G.align(p, q)
    assert (Y - X).abs().max() < 1e-10
    # zero weights drop points; unit weights are the default
    w = torch.ones(3, 8, dtype=F64)
    assert (G.align(p, q, w) - Y).abs().max() < 1e-14
    q_bad = q.clone()
    q_bad[:, -2:] += 10.0
    w[:, -2:] = 0
    assert (G.align(p, q_bad, w) - X).abs().max() < 1e-10


@pytest.mark.parametrize("name", ALIGN_GROUPS)
def test_align_reflection_safe(name):
    # q is a mirror image of p: the best orthogonal matrix is a reflection; align stays on the group
    G = getattr(torchlie, name)
    d = DIMS[name][2]
    p = torch.randn(4, 10, d, generator=_gen(110), dtype=F64)
    q = p.clone()
    q[..., 0] = -q[..., 0]
    Y = G.align(p, q)
    assert bool(G.is_valid(Y).all())
    assert bool((torch.linalg.det(Y[..., :d, :d]) > 0).all())
    rot_only = name in ("SO2", "SO3")
    for b in range(4):
        R, t, s = _umeyama_np(p[b].numpy(), q[b].numpy(), np.ones(10), rot_only, name.startswith("Sim"))
        expected = s * (R @ p[b].numpy().T).T + t
        assert np.abs(G.act(Y[b], p[b]).numpy() - expected).max() < 1e-12


@pytest.mark.parametrize("name", ALIGN_GROUPS)
def test_align_gradcheck_broadcast_and_errors(name):
    G, X, p, q, w = _align_case(name, 2, 6, 120)
    args = tuple(a.clone().requires_grad_(True) for a in (p, q, w))
    assert torch.autograd.gradcheck(G.align, args)
    # broadcasting: one point set p against a batch of q
    d = DIMS[name][2]
    Y = G.align(p[0], q)
    assert Y.shape == X.shape
    assert (Y[1] - G.align(p[0], q[1])).abs().max() < 1e-13
    assert G.align(p.float(), q.float()).dtype == torch.float32
    with pytest.raises(ValueError, match=rf"\(\.\.\., P, {d}\)"):
        G.align(p[..., :1], q)
    with pytest.raises(ValueError, match=rf"\(\.\.\., 6, {d}\)"):
        G.align(p, q[:, :5])
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        G.align(p, q, w[:, :5])
    with pytest.raises(TypeError, match="floating-point"):
        G.align(p.to(torch.int64), q)


def test_conversions_under_torch_func():
    # pure torch ops: vmap and the functional transforms apply directly
    R = SO3.random(6, generator=_gen(130), dtype=F64)
    q = SO3.to_quaternion(R)
    assert torch.equal(torch.func.vmap(SO3.to_quaternion)(R), q)
    J = torch.func.jacrev(SO3.from_quaternion)(q[0])
    assert J.shape == (3, 3, 4) and bool(torch.isfinite(J).all())
    Jq = torch.func.jacfwd(SO3.to_quaternion)(R[0])
    assert (Jq - torch.autograd.functional.jacobian(SO3.to_quaternion, R[0])).abs().max() < 1e-14
    v = torch.randn(6, 7, generator=_gen(131), dtype=F64)
    assert (torch.func.vmap(SE3.from_vec7)(v) - SE3.from_vec7(v)).abs().max() == 0


def test_error_message_names_shapes():
    with pytest.raises(ValueError, match=r"^SO3\.from_quaternion: expected quaternion of shape \(\.\.\., 4\), got \(3,\)$"):
        SO3.from_quaternion(torch.zeros(3))
    with pytest.raises(ValueError, match=r"got \(2, 5\)$"):
        SE3.to_vec7(torch.zeros(2, 5))


# ---------------------------------------------------------------------------------------------
# side="right" on retract and act_jacobian; check mode names the other similarity convention
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_retract_and_act_jacobian_right_side(name):
    G = getattr(torchlie, name)
    X = exp_ref(name, random_tangents(name, 3, scale=0.5, seed=21))
    d = random_tangents(name, 3, scale=0.3, seed=22)
    # against torch's matrix_exp: at most 5.2e-16 (|diff| / (|x| + 1)) measured over the groups
    torch.testing.assert_close(G.retract(X, d, side="right"), X @ exp_ref(name, d), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(G.retract(X, d), exp_ref(name, d) @ X, rtol=1e-12, atol=1e-12)
    p = random_points(name, 3, seed=23)
    J = G.act_jacobian(X, p, side="right")
    # independent: autograd of delta -> act(X matrix_exp(hat(delta)), p) at 0, per element
    for b in range(3):
        def f(delta):
            return G.act(X[b] @ torch.linalg.matrix_exp(G.hat(delta)), p[b])
        Jb = torch.autograd.functional.jacobian(f, torch.zeros(G.dof, dtype=torch.float64))
        torch.testing.assert_close(J[b], Jb, rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="side"):
        G.retract(X, d, side="middle")
    with pytest.raises(ValueError, match="side"):
        G.act_jacobian(X, p, side="up")


@pytest.mark.parametrize("name", ["Sim2", "Sim3"])
def test_check_mode_names_the_other_similarity_convention(name):
    G = getattr(torchlie, name)
    r = G.info.rotation_block
    R = exp_ref("SO3" if r == 3 else "SO2", random_tangents("SO3" if r == 3 else "SO2", scale=0.5, seed=24))
    n = G.matrix_size
    M = torch.eye(n, dtype=torch.float64)
    M[:r, :r] = 2.5 * R
    M[:r, r] = torch.arange(1.0, r + 1, dtype=torch.float64)
    with torchlie.checking():
        with pytest.raises(ValueError, match=r"\[sR t; 0 1\] similarity.*from_srt"):
            G.log(M)
        bad = M.clone()
        bad[0, 1] += 0.3  # not a similarity of either convention: no hint
        with pytest.raises(ValueError) as e:
            G.log(bad)
        assert "from_srt" not in str(e.value)


# ---------------------------------------------------------------------------------------------
# Euler angles, against scipy's Rotation for every sequence
_SEQS = [a + b + c for a in "xyz" for b in "xyz" for c in "xyz" if a != b and b != c]
_SEQS = _SEQS + [s.upper() for s in _SEQS]


@pytest.mark.parametrize("seq", _SEQS)
def test_euler_against_scipy(seq):
    from scipy.spatial.transform import Rotation as Rot
    import warnings

    SO3 = torchlie.SO3
    R = exp_ref("SO3", random_tangents("SO3", 64, scale=1.5, seed=31))
    ours = SO3.to_euler(R, seq)
    theirs = torch.from_numpy(Rot.from_matrix(R.numpy()).as_euler(seq))
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-12)
    torch.testing.assert_close(SO3.from_euler(theirs, seq), torch.from_numpy(
        Rot.from_euler(seq, theirs.numpy()).as_matrix()), rtol=0, atol=1e-12)
    torch.testing.assert_close(SO3.from_euler(ours, seq), R, rtol=0, atol=1e-12)
    # gimbal lock: the middle angle at its singular values
    proper = seq[0].lower() == seq[2].lower()
    mids = (0.0, math.pi) if proper else (math.pi / 2, -math.pi / 2)
    ang = torch.tensor([[0.4, m, -0.9] for m in mids], dtype=torch.float64)
    Rl = SO3.from_euler(ang, seq)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's gimbal-lock warning
        theirs = torch.from_numpy(Rot.from_matrix(Rl.numpy()).as_euler(seq))
    ours = SO3.to_euler(Rl, seq)
    torch.testing.assert_close(SO3.from_euler(ours, seq), Rl, rtol=0, atol=1e-12)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-9)


def test_euler_gradients_and_errors():
    SO3 = torchlie.SO3
    a = torch.tensor([[0.3, -0.7, 1.1]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: SO3.from_euler(a, "XYZ"), (a,))
    R0 = exp_ref("SO3", random_tangents("SO3", scale=1.0, seed=32))
    d = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda d: SO3.to_euler(torch.linalg.matrix_exp(SO3.hat(d)) @ R0, "zyx"), (d,))
    for bad in ("xxy", "xYz", "ab", "xyzx", 3):
        with pytest.raises(ValueError, match="seq"):
            SO3.to_euler(R0, bad)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        SO3.from_euler(torch.zeros(2, dtype=torch.float64), "xyz")


# ================================================================================ docs/api.md's table of the peers' calls
def _peer_table_rows():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text(encoding="utf-8")
    section = text.split("## Coming from lietorch / PyPose / Theseus / kornia", 1)[1].split("\n## ", 1)[0]
    return [line.split(" | ") for line in section.splitlines() if line.startswith("| ") and "---" not in line][1:]


def test_api_peer_table_names_torchlie_functions_that_exist():
    import re

    rows = _peer_table_rows()
    assert len(rows) >= 40
    assert {r[0].strip("| ") for r in rows} == {"lietorch", "PyPose", "Theseus", "kornia", "scipy"}
    names = set()
    for r in rows:
        names |= set(re.findall(r"\b(SO2|SE2|Sim2|SO3|SE3|Sim3|G)\.(\w+)\(", r[-1]))
    assert len(names) >= 30
    for group, fn in names:
        groups = torchlie.ALL_GROUPS if group == "G" else (getattr(torchlie, group),)
        for G in groups:
            assert callable(getattr(G, fn, None)), f"{G.name}.{fn} in docs/api.md does not exist"


def test_api_peer_table_reorderings():
    # the rows that reorder a peer's layout into from_vec7's (t, qx, qy, qz, qw)
    g = _gen(45)
    t, q = torch.randn(5, 3, generator=g, dtype=F64), torch.randn(5, 4, generator=g, dtype=F64)  # q in wxyz
    X = SE3.from_rt(SO3.from_quaternion(q, order="wxyz"), t)
    v = torch.cat((t, q), -1)                          # Theseus' x_y_z_quaternion layout
    assert (SE3.from_vec7(torch.cat((v[..., :3], v[..., 4:], v[..., 3:4]), -1)) - X).abs().max() < 1e-15
    assert (SE3.from_vec7(torch.cat((t, q[..., 1:], q[..., :1]), -1)) - X).abs().max() < 1e-15
    theta = torch.randn(5, 1, generator=g, dtype=F64)
    Z = SE2.from_rt(SO2.exp(theta), t[:, :2])
    assert (SE2.to_xytheta(Z)[:, 2:] - torch.atan2(theta.sin(), theta.cos())).abs().max() < 1e-14
    assert (SO2.from_complex(torch.view_as_real(SO2.to_complex(SO2.exp(theta)))) - SO2.exp(theta)).abs().max() < 1e-15


@pytest.mark.parametrize("name", ALIGN_GROUPS)
def test_align_degenerate_point_sets(name):
    """Collinear points (and, for the rigid groups, coincident ones) leave the rotation about the
    line undetermined: align returns one of the minimisers, a proper element that maps exact
    data with zero residual. Sim2 / Sim3 of coincident points have no scale: NaN, not a number."""
    G = getattr(torchlie, name)
    d = DIMS[name][2]
    g = _gen(91)
    X = G.exp(0.8 * torch.randn(4, DIMS[name][0], generator=g, dtype=F64))
    direction = torch.randn(4, 1, d, generator=g, dtype=F64)
    offset = 0 if name in ("SO2", "SO3") else torch.randn(4, 1, d, generator=g, dtype=F64)
    p = torch.linspace(-1, 2, 9, dtype=F64)[:, None] * direction + offset
    q = G.act(X[:, None], p)
    A = G.align(p, q)
    assert torch.isfinite(A).all()
    assert (G.act(A[:, None], p) - q).abs().max() < 1e-12
    R = A[..., :d, :d]
    scale = torch.linalg.det(R).abs() ** (1 / d)
    assert torch.allclose(torch.linalg.det(R / scale[..., None, None]), torch.ones(4, dtype=F64), atol=1e-12)
    coincident = torch.randn(4, 1, d, generator=g, dtype=F64).expand(4, 5, d)
    Ac = G.align(coincident, G.act(X[:, None], coincident))
    if name in ("Sim2", "Sim3"):
        assert not torch.isfinite(Ac).all(dim=(-1, -2)).any()
    else:
        assert torch.isfinite(Ac).all()
        assert (G.act(Ac[:, None], coincident) - G.act(X[:, None], coincident)).abs().max() < 1e-12

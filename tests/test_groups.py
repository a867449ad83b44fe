"""One generic suite, parametrised over the 8 groups and the curated hard elements.

Every expected value comes from an independent reference: torch.linalg.matrix_exp of
alg(v), an mpmath matrix exponential, torch.linalg.inv, conjugation (eq 17), autograd
of the definitions, the note's closed forms, or group properties.
"""
from __future__ import annotations

import functools
import math

import pytest
import torch

import torchlie.testing as tlt
from conftest import (CURATED, DIMS, GROUP_NAMES, NOTE_GENERATORS, ROT, TRANS, act_ref, adjoint_ref, api_ops, call,
                      curated_batch, curated_params, exp_ref, expm_mp, group, hat_ref, inverse_adjoint_mp,
                      jr_jl_ref, max_abs, max_rel, op_params, random_elements, random_points, random_tangents,
                      rel_err, rotation_angle, standard_inputs, vee_ref)

F64 = torch.float64
EPS64 = torch.finfo(F64).eps
ALL = pytest.mark.parametrize("name", GROUP_NAMES)


@functools.lru_cache(maxsize=None)
def _mp_element(name, label):
    v = dict(CURATED[name])[label]
    return expm_mp(name, v)


def _curated_X(name, exclude=()):
    labels, V, _ = curated_batch(name, exclude)
    X = torch.stack([_mp_element(name, l) for l in labels])
    return labels, V, X


def _fmt(labels, errs):
    return ", ".join(f"{l}: {e:.3g}" for l, e in zip(labels, errs.tolist()))


# --------------------------------------------------------------------------------------
# static description
# --------------------------------------------------------------------------------------
@ALL
def test_dims(name):
    G = group(name)
    k, n, d = DIMS[name]
    assert G.name == name
    assert (G.dof, G.matrix_size, G.point_dim) == (k, n, d)


@ALL
def test_generators_match_note_and_groups_table(name):
    from torchlie._groups import GROUPS

    G = group(name)
    table = torch.tensor(GROUPS[name].generators, dtype=F64)
    assert torch.equal(table, NOTE_GENERATORS[name])
    g = G.generators(dtype=F64)
    assert g.shape == NOTE_GENERATORS[name].shape
    assert g.dtype == F64
    assert torch.equal(g, NOTE_GENERATORS[name])
    g32 = G.generators(dtype=torch.float32)
    assert g32.dtype == torch.float32
    assert torch.equal(g32.double(), NOTE_GENERATORS[name])
    # generators are mutually orthogonal (what vee's least-squares formula relies on)
    flat = NOTE_GENERATORS[name].flatten(1)
    gram = flat @ flat.T
    assert torch.equal(gram, torch.diag(torch.diagonal(gram)))


@ALL
def test_hat_vee(name):
    G = group(name)
    k, n, _ = DIMS[name]
    v = random_tangents(name, 5, 2, scale=1.3)
    H = G.hat(v)
    assert H.shape == (5, 2, n, n)
    torch.testing.assert_close(H, hat_ref(name, v), rtol=0, atol=1e-15)
    torch.testing.assert_close(G.vee(H), v, rtol=0, atol=1e-15)
    # vee of an arbitrary matrix: least-squares (Frobenius) coefficients
    M = torch.randn(4, n, n, dtype=F64, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(G.vee(M), vee_ref(name, M), rtol=1e-14, atol=1e-15)
    # hat(vee(M)) is the orthogonal projection onto the algebra: residual orthogonal to it
    P = G.hat(G.vee(M))
    resid = M - P
    inner = torch.einsum("ijk,bjk->bi", NOTE_GENERATORS[name], resid)
    assert inner.abs().max() < 1e-13


# --------------------------------------------------------------------------------------
# exp / log
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,label,v", curated_params())
def test_exp_curated_vs_mpmath_and_matrix_exp(name, label, v):
    G = group(name)
    X = G.exp(v[None])[0]
    ref = _mp_element(name, label)
    err = max_rel(X, ref)
    assert err <= 1e-12, f"{name}.exp({label}) rel err {err:.3g} vs mpmath expm"
    err2 = max_rel(X, exp_ref(name, v))
    assert err2 <= 1e-12, f"{name}.exp({label}) rel err {err2:.3g} vs torch.linalg.matrix_exp"


@ALL
@pytest.mark.parametrize("scale", [1e-12, 1e-9, 1e-7, 1e-5, 1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0, 2.0])
def test_exp_vs_matrix_exp_scales(name, scale):
    G = group(name)
    k = DIMS[name][0]
    d = torch.randn(16, k, dtype=F64, generator=torch.Generator().manual_seed(11))
    d = d / d.norm(dim=-1, keepdim=True)
    v = scale * d
    X = G.exp(v)
    ref = exp_ref(name, v)
    errs = rel_err(X, ref)
    assert errs.max() <= 1e-12, f"{name}.exp at scale {scale}: max rel err {errs.max():.3g}"


@ALL
def test_exp_zero_is_identity_exactly(name):
    G = group(name)
    k, n, _ = DIMS[name]
    for dt in (torch.float32, F64):
        X = G.exp(torch.zeros(3, k, dtype=dt))
        assert X.dtype == dt
        assert torch.equal(X, torch.eye(n, dtype=dt).expand(3, n, n))


def _log_tol(name, label, v):
    rtol = 1e-11 if "pi" in label else 1e-12
    return 1e-14 + rtol * (1.0 + float(v.norm()))


@pytest.mark.parametrize("name,label,v", curated_params())
def test_log_of_exp_roundtrip(name, label, v):
    G = group(name)
    assert rotation_angle(name, v) < math.pi
    X = _mp_element(name, label)
    got = G.log(X[None])[0]
    err = max_abs(got, v)
    tol = _log_tol(name, label, v)
    assert err <= tol, f"{name}.log(exp({label})) abs err {err:.3g} > {tol:.3g}; got {got.tolist()}"
    got2 = G.log(G.exp(v[None]))[0]
    err2 = max_abs(got2, v)
    assert err2 <= tol, f"{name}.log(G.exp({label})) abs err {err2:.3g} > {tol:.3g}"


@ALL
def test_exp_of_log_random(name):
    G = group(name)
    X = random_elements(name, 32, scale=0.8, seed=4)
    v = G.log(X)
    errs = rel_err(exp_ref(name, v), X)
    assert errs.max() <= 1e-12, errs.max()


@pytest.mark.parametrize("name", ["SO2", "SO3", "SE3", "Sim3", "SE2", "Sim2"])
def test_log_at_exactly_pi_has_angle_pi(name):
    G = group(name)
    k = DIMS[name][0]
    v = torch.zeros(k, dtype=F64)
    idx = ROT[name]
    if len(idx) == 1:
        v[idx[0]] = math.pi
    else:
        axis = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
        v[idx] = math.pi * axis / axis.norm()
    if name in TRANS:
        v[TRANS[name]] = 0.4
    X = expm_mp(name, v)
    out = G.log(X[None])[0]
    assert torch.isfinite(out).all()
    assert abs(float(out[idx].norm()) - math.pi) < 1e-7
    # exp(log(X)) == X whichever branch was chosen
    assert max_rel(exp_ref(name, out), X) < 1e-9


# --------------------------------------------------------------------------------------
# inverse, compose, act
# --------------------------------------------------------------------------------------
@ALL
def test_inv_vs_linalg_inv(name):
    G = group(name)
    labels, V, X = _curated_X(name)
    got = G.inv(X)
    ref = torch.linalg.inv(X)
    cond = torch.linalg.cond(X)
    tol = torch.clamp(20 * EPS64 * cond, min=1e-12)
    errs = rel_err(got, ref)
    bad = errs > tol
    assert not bad.any(), "inv rel err: " + _fmt(labels, errs)
    # X @ inv(X) == I
    eye = torch.eye(X.shape[-1], dtype=F64)
    prod_err = (X @ got - eye).flatten(1).norm(dim=-1)
    assert (prod_err <= 20 * EPS64 * cond + 1e-12).all(), _fmt(labels, prod_err)


@ALL
def test_compose_vs_matmul_and_broadcasting(name):
    G = group(name)
    n = DIMS[name][1]
    labels, V, X = _curated_X(name)
    Y = X.flip(0)
    got = G.compose(X, Y)
    ref = X @ Y
    scale = X.flatten(1).norm(dim=-1) * Y.flatten(1).norm(dim=-1) / ref.flatten(1).norm(dim=-1)
    errs = rel_err(got, ref)
    assert (errs <= 1e-13 * scale).all(), _fmt(labels, errs)
    # broadcasting (B,1,n,n) x (1,M,n,n) -> (B,M,n,n)
    A = random_elements(name, 3, 1, seed=1)
    B = random_elements(name, 1, 4, seed=2)
    C = G.compose(A, B)
    assert C.shape == (3, 4, n, n)
    torch.testing.assert_close(C, A @ B, rtol=1e-13, atol=1e-14)
    # unbatched with batched
    C2 = G.compose(A[0, 0], B[0])
    assert C2.shape == (4, n, n)
    torch.testing.assert_close(C2, A[0, 0] @ B[0], rtol=1e-13, atol=1e-14)


# (name, homogeneous points?): SO2 / SO3 have d == n, their Euclidean points are homogeneous
POINT_KINDS = [pytest.param(p.values[0], p.values[1] == "act_h", id=f"{p.values[0]}-{p.values[1] == 'act_h'}")
               for p in op_params(["act", "act_h"])]


@pytest.mark.parametrize("name,homogeneous", POINT_KINDS)
def test_act_vs_homogeneous_definition(name, homogeneous):
    G = group(name)
    k, n, d = DIMS[name]
    labels, V, X = _curated_X(name)
    p = random_points(name, X.shape[0], homogeneous=homogeneous)
    got = G.act(X, p)
    ref = act_ref(name, X, p)
    assert got.shape == ref.shape
    errs = rel_err(got, ref)
    assert errs.max() <= 1e-12, _fmt(labels, errs)
    # broadcasting: (B,1,n,n) with (1,P,m) -> (B,P,m)
    Xb = random_elements(name, 3, 1, seed=5)
    pb = random_points(name, 1, 4, homogeneous=homogeneous, seed=6)
    out = G.act(Xb, pb)
    assert out.shape == (3, 4, pb.shape[-1])
    torch.testing.assert_close(out, act_ref(name, Xb.expand(3, 4, n, n), pb.expand(3, 4, -1)),
                               rtol=1e-12, atol=1e-13)


def test_act_explicit_rigid_and_similarity():
    # SE3: R p + t;  Sim3: s (R p + t), X = [R t; 0 1/s] (eq 131);  SE2/Sim2 alike
    g = torch.Generator().manual_seed(0)
    w = torch.randn(3, dtype=F64, generator=g)
    R = torch.linalg.matrix_exp(hat_ref("SO3", w))
    t = torch.randn(3, dtype=F64, generator=g)
    p = torch.randn(5, 3, dtype=F64, generator=g)
    s = 2.5
    X = torch.eye(4, dtype=F64)
    X[:3, :3], X[:3, 3] = R, t
    torch.testing.assert_close(group("SE3").act(X, p), p @ R.T + t, rtol=1e-13, atol=1e-13)
    X[3, 3] = 1 / s
    torch.testing.assert_close(group("Sim3").act(X, p), s * (p @ R.T + t), rtol=1e-13, atol=1e-13)
    th = 0.7
    R2 = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=F64)
    X2 = torch.eye(3, dtype=F64)
    X2[:2, :2], X2[:2, 2] = R2, t[:2]
    torch.testing.assert_close(group("SE2").act(X2, p[:, :2]), p[:, :2] @ R2.T + t[:2])
    X2[2, 2] = 1 / s
    torch.testing.assert_close(group("Sim2").act(X2, p[:, :2]), s * (p[:, :2] @ R2.T + t[:2]))
    torch.testing.assert_close(group("SO3").act(R, p), p @ R.T)
    torch.testing.assert_close(group("SO2").act(R2, p[:, :2]), p[:, :2] @ R2.T)


# --------------------------------------------------------------------------------------
# adjoint
# --------------------------------------------------------------------------------------
@ALL
def test_adjoint_vs_conjugation(name):
    G = group(name)
    labels, V, X = _curated_X(name)
    got = G.adjoint(X)
    k = DIMS[name][0]
    assert got.shape == (X.shape[0], k, k)
    ref = adjoint_ref(name, X)
    errs = rel_err(got, ref)
    cond = torch.linalg.cond(X)
    tol = torch.clamp(20 * EPS64 * cond, min=1e-12)
    assert (errs <= tol).all(), _fmt(labels, errs)


def _skew(w):
    return hat_ref("SO3", w)


@pytest.mark.parametrize("name", ["SO2", "SE2", "Sim2", "SO3", "SE3", "Sim3"])
def test_adjoint_closed_forms_of_note(name):
    # eq 44, 55, 70, 110, 127, 153
    G = group(name)
    X = random_elements(name, 4, scale=0.9, seed=9)
    A = G.adjoint(X)
    B = torch.zeros_like(A)
    for b in range(X.shape[0]):
        x = X[b]
        if name == "SO2":
            B[b] = torch.eye(1, dtype=F64)
        elif name == "SO3":
            B[b] = x
        elif name in ("SE2", "Sim2"):
            R, t, s = x[:2, :2], x[:2, 2], 1.0 / x[2, 2]
            B[b, :2, :2] = s * R
            B[b, 0, 2], B[b, 1, 2] = s * t[1], -s * t[0]
            B[b, 2, 2] = 1
            if name == "Sim2":
                B[b, 0, 3], B[b, 1, 3] = -s * t[0], -s * t[1]
                B[b, 3, 3] = 1
        else:
            R, t, s = x[:3, :3], x[:3, 3], 1.0 / x[3, 3]
            B[b, :3, :3] = s * R
            B[b, :3, 3:6] = s * _skew(t) @ R
            B[b, 3:6, 3:6] = R
            if name == "Sim3":
                B[b, :3, 6] = -s * t
                B[b, 6, 6] = 1
    torch.testing.assert_close(A, B, rtol=1e-12, atol=1e-13)


@ALL
def test_adjoint_homomorphism(name):
    G = group(name)
    X = random_elements(name, 6, scale=0.8, seed=1)
    Y = random_elements(name, 6, scale=0.8, seed=2)
    AXY = G.adjoint(X @ Y)
    torch.testing.assert_close(AXY, G.adjoint(X) @ G.adjoint(Y), rtol=1e-11, atol=1e-12)
    # Adj(X^-1) = Adj(X)^-1, the right side exact (mpmath), not torch.linalg.inv of G.adjoint(X):
    # SL3 adjoints have condition numbers near 1e5, so a float64 inverse turns last-bit
    # differences of G.adjoint(X) into 1e-11 relative ones (measured: 3 of 40 seeds over the
    # tolerance for SL3, the worst by 244x, and 1 for Aff2; against the exact side the worst of
    # 20 seeds is 0.016x the tolerance, SL3).
    torch.testing.assert_close(G.adjoint(torch.linalg.inv(X)), inverse_adjoint_mp(name, X),
                               rtol=1e-11, atol=1e-12)
    # eq 22: exp(Adj_X a) = X exp(a) X^-1
    a = random_tangents(name, 6, scale=0.3, seed=3)
    lhs = exp_ref(name, (G.adjoint(X) @ a.unsqueeze(-1)).squeeze(-1))
    rhs = X @ exp_ref(name, a) @ torch.linalg.inv(X)
    torch.testing.assert_close(lhs, rhs, rtol=1e-11, atol=1e-12)


@ALL
def test_adjoint_apply_and_transpose_apply(name):
    G = group(name)
    k = DIMS[name][0]
    labels, V, X = _curated_X(name)
    m = X.shape[0]
    a = random_tangents(name, m, scale=1.0, seed=7)
    A = adjoint_ref(name, X)
    got = G.adjoint_apply(X, a)
    ref = (A @ a.unsqueeze(-1)).squeeze(-1)
    errs = rel_err(got, ref)
    assert errs.max() <= 1e-11, _fmt(labels, errs)
    got_t = G.adjoint_transpose_apply(X, a)
    ref_t = (A.transpose(-1, -2) @ a.unsqueeze(-1)).squeeze(-1)
    errs = rel_err(got_t, ref_t)
    assert errs.max() <= 1e-11, _fmt(labels, errs)
    # broadcasting (B,1,n,n) x (1,M,k)
    Xb = random_elements(name, 3, 1, seed=8)
    ab = random_tangents(name, 1, 5, seed=9)
    out = G.adjoint_apply(Xb, ab)
    assert out.shape == (3, 5, k)
    Ab = adjoint_ref(name, Xb)
    torch.testing.assert_close(out, (Ab @ ab.unsqueeze(-1)).squeeze(-1), rtol=1e-12, atol=1e-13)
    out_t = G.adjoint_transpose_apply(Xb, ab)
    assert out_t.shape == (3, 5, k)
    torch.testing.assert_close(out_t, (Ab.transpose(-1, -2) @ ab.unsqueeze(-1)).squeeze(-1),
                               rtol=1e-12, atol=1e-13)


# --------------------------------------------------------------------------------------
# act_jacobian
# --------------------------------------------------------------------------------------
def _act_jacobian_ref(name, X, p):
    k = DIMS[name][0]

    def f(delta):
        return act_ref(name, exp_ref(name, delta) @ X, p)

    return torch.autograd.functional.jacobian(f, torch.zeros(k, dtype=F64))


@pytest.mark.parametrize("name,homogeneous", POINT_KINDS)
def test_act_jacobian_vs_autograd_of_definition(name, homogeneous):
    G = group(name)
    k, n, d = DIMS[name]
    labels, V, X = _curated_X(name)
    p = random_points(name, X.shape[0], homogeneous=homogeneous, seed=3)
    got = G.act_jacobian(X, p)
    m = n if homogeneous else d
    assert got.shape == (X.shape[0], m, k)
    ref = torch.stack([_act_jacobian_ref(name, X[i], p[i]) for i in range(X.shape[0])])
    errs = rel_err(got, ref)
    assert errs.max() <= 1e-10, _fmt(labels, errs)
    # eq 35 for the homogeneous action: columns G_i X p
    if homogeneous or n == d:
        Xp = (X @ p.unsqueeze(-1)).squeeze(-1)
        eq35 = torch.einsum("ijk,bk->bji", NOTE_GENERATORS[name], Xp)
        torch.testing.assert_close(got, eq35, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------
# Jacobians jl / jr
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,label,v", curated_params())
def test_jl_jr_vs_autograd_of_definition(name, label, v):
    G = group(name)
    jr_ref, jl_ref = jr_jl_ref(name, v)
    jr = G.jr(v[None])[0]
    jl = G.jl(v[None])[0]
    tol = 1e-10
    e_r, e_l = max_rel(jr, jr_ref), max_rel(jl, jl_ref)
    assert e_r <= tol, f"{name}.jr({label}) rel err {e_r:.3g}"
    assert e_l <= tol, f"{name}.jl({label}) rel err {e_l:.3g}"


@pytest.mark.parametrize("name,label,v", curated_params())
def test_jacobian_identities(name, label, v):
    G = group(name)
    k = DIMS[name][0]
    vb = v[None]
    jl, jr, jli, jri = G.jl(vb)[0], G.jr(vb)[0], G.jl_inv(vb)[0], G.jr_inv(vb)[0]
    eye = torch.eye(k, dtype=F64)
    c = float(torch.linalg.cond(jl))
    tol = max(1e-11, 100 * EPS64 * c)
    assert max_abs(jl @ jli, eye) <= tol, f"{name} jl jl_inv - I: {max_abs(jl @ jli, eye):.3g}"
    assert max_abs(jli @ jl, eye) <= tol
    assert max_abs(jr @ jri, eye) <= tol, f"{name} jr jr_inv - I: {max_abs(jr @ jri, eye):.3g}"
    # jr(v) = jl(-v)
    assert max_rel(jr, G.jl(-vb)[0]) <= 1e-12
    assert max_rel(jri, G.jl_inv(-vb)[0]) <= 1e-12
    # jl(v) = Adj_exp(v) jr(v)
    Adj = adjoint_ref(name, exp_ref(name, v))
    assert max_rel(jl, Adj @ jr) <= 1e-10
    if label == "identity":
        assert max_abs(jl, eye) <= 1e-15 and max_abs(jri, eye) <= 1e-15


# --------------------------------------------------------------------------------------
# interpolation, retraction
# --------------------------------------------------------------------------------------
def _interp_pairs(name, m=5):
    X = random_elements(name, m, scale=0.7, seed=21)
    w = random_tangents(name, m, scale=0.6, seed=22)
    Y = exp_ref(name, w) @ X
    return X, Y, w


@ALL
@pytest.mark.parametrize("t", [0.0, 0.25, 0.5, 1.0, 1.7])
def test_interpolate_eq7(name, t):
    G = group(name)
    X, Y, w = _interp_pairs(name)
    got = G.interpolate(X, Y, t)
    ref = exp_ref(name, t * w) @ X  # eq 7 with log(Y X^-1) = w by construction
    errs = rel_err(got, ref)
    assert errs.max() <= 1e-11, errs
    # tensor t with batch shape
    tt = torch.full((X.shape[0],), t, dtype=F64)
    got_t = G.interpolate(X, Y, tt)
    torch.testing.assert_close(got_t, ref, rtol=1e-11, atol=1e-12)


@ALL
def test_interpolate_eq8_to_10_and_scipy(name):
    import scipy.linalg

    G = group(name)
    X, Y, w = _interp_pairs(name)
    torch.testing.assert_close(G.interpolate(X, Y, 0.0), X, rtol=1e-12, atol=1e-12)  # eq 8
    torch.testing.assert_close(G.interpolate(X, Y, 1.0), Y, rtol=1e-11, atol=1e-11)  # eq 9
    H = G.interpolate(X, Y, 0.5)
    lhs = H @ torch.linalg.inv(X)
    rhs = Y @ torch.linalg.inv(H)
    torch.testing.assert_close(lhs, rhs, rtol=1e-11, atol=1e-11)  # eq 10
    # eq 7 with scipy's principal logm
    for b in range(X.shape[0]):
        L = scipy.linalg.logm((Y[b] @ torch.linalg.inv(X[b])).numpy())
        L = torch.from_numpy(L.real.copy())
        ref = torch.linalg.matrix_exp(0.3 * L) @ X[b]
        torch.testing.assert_close(G.interpolate(X[b], Y[b], 0.3), ref, rtol=1e-10, atol=1e-10)
    # per-element t broadcasting with a batch
    tt = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0], dtype=F64)
    ref = exp_ref(name, tt[:, None] * w) @ X
    torch.testing.assert_close(G.interpolate(X, Y, tt), ref, rtol=1e-11, atol=1e-12)


@ALL
def test_retract(name):
    G = group(name)
    labels, V, X = _curated_X(name)
    d = random_tangents(name, X.shape[0], scale=0.4, seed=31)
    got = G.retract(X, d)
    ref = exp_ref(name, d) @ X
    errs = rel_err(got, ref)
    assert errs.max() <= 1e-12, _fmt(labels, errs)
    # broadcasting
    out = G.retract(X[:2, None], d[None, :3])
    assert out.shape == (2, 3) + X.shape[-2:]
    torch.testing.assert_close(out, exp_ref(name, d[None, :3]) @ X[:2, None], rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------
# identity / random / is_valid / project
# --------------------------------------------------------------------------------------
@ALL
def test_identity_random_is_valid(name):
    G = group(name)
    n = DIMS[name][1]
    I = G.identity(2, 3, dtype=F64)
    assert I.shape == (2, 3, n, n) and I.dtype == F64
    assert torch.equal(I, torch.eye(n, dtype=F64).expand(2, 3, n, n))
    assert G.identity(dtype=torch.float32).shape == (n, n)
    assert G.is_valid(I).all()
    R = G.random(7, dtype=F64, generator=torch.Generator().manual_seed(5))
    assert R.shape == (7, n, n) and R.dtype == F64
    valid = G.is_valid(R)
    assert valid.shape == (7,) and valid.dtype == torch.bool
    assert valid.all()
    R2 = G.random(7, dtype=F64, generator=torch.Generator().manual_seed(5))
    assert torch.equal(R, R2), "random with the same generator seed must be reproducible"
    R3 = G.random(7, dtype=torch.float32)
    assert R3.dtype == torch.float32
    tlt.assert_on_group(R3, G)
    # random elements are not all the identity
    assert (R - torch.eye(n, dtype=F64)).abs().max() > 1e-3
    # curated elements are valid
    labels, V, X = _curated_X(name)
    ok = G.is_valid(X)
    assert ok.all(), [l for l, o in zip(labels, ok.tolist()) if not o]
    # clearly invalid
    assert not G.is_valid(2 * torch.eye(n, dtype=F64)).any()
    assert not G.is_valid(torch.zeros(n, n, dtype=F64)).any()


@ALL
def test_project(name):
    G = group(name)
    X = random_elements(name, 8, scale=0.8, seed=41)
    noise = 1e-6 * torch.randn(X.shape, dtype=F64, generator=torch.Generator().manual_seed(42))
    Xn = X + noise
    assert not G.is_valid(X + 1e-3 * noise / 1e-6, atol=1e-6).any()
    P = G.project(Xn)
    assert P.shape == X.shape
    tlt.assert_on_group(P, G)
    tlt.assert_on_group(P, G, atol=1e-10)
    assert (P - X).abs().max() < 1e-5
    # projection of a valid element is (numerically) itself; idempotent
    torch.testing.assert_close(G.project(X), X, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(G.project(P), P, rtol=1e-10, atol=1e-10)
    # round trip through log/exp
    torch.testing.assert_close(exp_ref(name, G.log(P)), P, rtol=1e-10, atol=1e-10)


# --------------------------------------------------------------------------------------
# dtype, contiguity, zero-size and non-contiguous inputs, for every op
# --------------------------------------------------------------------------------------
def make_inputs(name, op, batch=(3,), dtype=F64, seed=0):
    """op's arguments (conftest's table): elements and tangents of seed + 1 + position, points
    of seed, the algebra element alg(tangent) for vee."""
    return standard_inputs(name, op, batch, dtype, 0.6,
                           lambda kind, i: seed if kind in ("point", "hpoint") else seed + 1 + i)


OPS = api_ops(python=("hat", "vee"))  # every public op (both point kinds), hat and vee


@pytest.mark.parametrize("name,op", op_params(OPS))
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_output_dtype_and_contiguity(name, op, dtype):
    G = group(name)
    args = make_inputs(name, op, dtype=dtype)
    out = call(G, op, *args)
    assert out.dtype == dtype
    assert out.is_contiguous()
    assert out.shape[0] == 3


@ALL
@pytest.mark.parametrize("op", ["exp", "log", "compose", "act", "adjoint", "jr"])
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_dtypes_accepted(name, op, dtype):
    G = group(name)
    args = make_inputs(name, op, dtype=dtype)
    out = call(G, op, *args)
    assert out.dtype == dtype
    ref = call(G, op, *[a.double() for a in args])
    tol = 8 * torch.finfo(dtype).eps * max(1.0, float(ref.abs().max()))
    assert max_abs(out, ref) <= tol


@pytest.mark.parametrize("name,op", op_params(OPS))
def test_zero_size_batch(name, op):
    G = group(name)
    args = make_inputs(name, op, batch=(0,))
    ref_shape = call(G, op, *make_inputs(name, op, batch=(2,))).shape
    out = call(G, op, *args)
    assert out.shape == (0,) + ref_shape[1:]
    args = make_inputs(name, op, batch=(2, 0))
    out = call(G, op, *args)
    assert out.shape == (2, 0) + ref_shape[1:]


def _non_contiguous(a, how):
    if how == "transposed":
        if a.dim() >= 3:  # matrix: store transposed, view back
            b = a.transpose(-1, -2).contiguous().transpose(-1, -2)
        else:  # vectors: store as (k, B), view as (B, k)
            b = a.transpose(0, -1).contiguous().transpose(0, -1)
    else:  # sliced: every other element of a larger buffer, along batch and last dim
        big = torch.zeros((a.shape[0] * 2,) + a.shape[1:-1] + (a.shape[-1] * 2,), dtype=a.dtype)
        big[::2, ..., ::2] = a
        b = big[::2, ..., ::2]
    assert torch.equal(b, a)
    if a.numel() > 1 and a.shape[-1] > 1:
        assert not b.is_contiguous()
    return b


@pytest.mark.parametrize("name,op", op_params(OPS))
@pytest.mark.parametrize("how", ["transposed", "sliced"])
def test_non_contiguous_inputs(name, op, how):
    G = group(name)
    args = make_inputs(name, op, batch=(4,))
    ref = call(G, op, *args)
    nc = [_non_contiguous(a, how) for a in args]
    out = call(G, op, *nc)
    torch.testing.assert_close(out, ref, rtol=1e-14, atol=1e-15)
    # broadcast (stride-0) inputs
    ex = [a[:1].expand_as(a) for a in args]
    out = call(G, op, *ex)
    ref1 = call(G, op, *[a[:1] for a in args])
    torch.testing.assert_close(out, ref1.expand_as(out), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_large_batch_multithreaded(name):
    # the C++ kernels may split large batches over threads: results must not depend on it
    G = group(name)
    v = random_tangents(name, 4096, scale=0.8, seed=51)
    p = random_points(name, 4096, seed=52)
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        X = G.exp(v)
        L = G.log(X)
        J = G.jr(v)
        q = G.act(X, p)
    finally:
        torch.set_num_threads(old)
    idx = torch.arange(0, 4096, 409)
    torch.testing.assert_close(X[idx], G.exp(v[idx]), rtol=0, atol=0)
    torch.testing.assert_close(L[idx], G.log(X[idx]), rtol=0, atol=0)
    torch.testing.assert_close(J[idx], G.jr(v[idx]), rtol=0, atol=0)
    torch.testing.assert_close(q[idx], G.act(X[idx], p[idx]), rtol=0, atol=0)
    torch.testing.assert_close(X, exp_ref(name, v), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------
# property-based (hypothesis)
# --------------------------------------------------------------------------------------
from hypothesis import given, settings, strategies as st  # noqa: E402


def _tangent_strategy(name):
    k = DIMS[name][0]
    return st.lists(st.floats(-1.5, 1.5, allow_nan=False), min_size=k, max_size=k).map(
        lambda xs: torch.tensor(xs, dtype=F64))


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_hypothesis_exp_log_adjoint(name):
    G = group(name)

    @settings(max_examples=40, deadline=None, derandomize=True, database=None)
    @given(_tangent_strategy(name), _tangent_strategy(name))
    def check(v, a):
        if rotation_angle(name, v) > math.pi - 0.05:
            return
        if name in ("SL3", "Aff2"):
            # principal log: eigenvalues of alg(v) with |imag| < pi
            ev = torch.linalg.eigvals(hat_ref(name, v))
            diffs = ev[:, None] - ev[None, :]
            if diffs.imag.abs().max() > math.pi - 0.05:
                return
        X = G.exp(v[None])[0]
        ref = exp_ref(name, v)
        assert max_rel(X, ref) <= 1e-12
        assert max_abs(G.log(X[None])[0], v) <= 1e-11 * (1 + float(v.norm()))
        torch.testing.assert_close(G.adjoint_apply(X, a), vee_ref(name, ref @ hat_ref(name, a) @
                                   torch.linalg.inv(ref)), rtol=1e-11, atol=1e-11)

    check()

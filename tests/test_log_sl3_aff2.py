"""SL3 and Aff2 log over the whole domain where a real principal logarithm exists: large
dilations (entries 1e+-150), ill-conditioned non-normal matrices, complex eigenvalue pairs near
the negative real axis, against a 80-digit mpmath reference (the eigendecomposition of the
float64 input, logged in mpmath) and scipy.linalg.logm on the same inputs; NaN within the
documented tolerance of the negative real axis (csrc/core/matrix_functions.h, docs/api.md)."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import scipy.linalg
import torch

import torchlie

F64 = torch.float64
# scipy reports its own error estimate on the ill-conditioned inputs: expected here
pytestmark = pytest.mark.filterwarnings("ignore:logm result may be inaccurate", "ignore:.*may be nearly singular")


def _mp_log_mp(M):
    """The principal logarithm of an mpmath matrix (diagonalisable), in the working precision."""
    E, V = mpmath.eig(M)
    return V * mpmath.diag([mpmath.log(e) for e in E]) * mpmath.inverse(V)


def _mp_log(A):
    """log of the float64 matrix A in 80-digit arithmetic (A diagonalisable)."""
    with mpmath.workdps(80):
        R = _mp_log_mp(mpmath.matrix(A.tolist()))
        return np.array([[float(mpmath.re(R[i, j])) for j in range(3)] for i in range(3)])


def _rel(L, ref):
    return float(np.abs(L - ref).max() / np.abs(ref).max())


def _log_matrix(G, X):
    return G.hat(G.log(torch.as_tensor(X, dtype=F64))).numpy()


def _scipy_log(X):
    return scipy.linalg.logm(X).real


def _algebra(G, M):
    """The least-squares projection of the 3 x 3 M onto G's algebra (hat(vee(M))): a float64 input
    is on the group only to rounding (det 1 + O(eps)), and the trace log(det X) of its exact
    logarithm has no tangent coordinate; errors are compared on the algebra part."""
    return G.hat(G.vee(torch.as_tensor(M, dtype=F64))).numpy()


_EPS = np.finfo(np.float64).eps
# near the identity the C++ logarithm is a series in double (see _series_domain); elsewhere its
# Schur form works in x87 extended precision where long double has a 64-bit significand
# (csrc/core/matrix_functions.h, LogmWorking): there every element is at least as accurate as
# scipy's logm, or within the rounding of the float64 result (4 eps relative to its largest
# entry); in double (other platforms) within a small factor of scipy or of eps cond(X)
EXTENDED = np.finfo(np.longdouble).nmant == 63


def _at_least_as_accurate(ours, theirs, X):
    if EXTENDED:
        return ours <= max(theirs, 4 * _EPS)
    return ours <= 16 * max(theirs, _EPS * np.linalg.cond(X))


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
@pytest.mark.parametrize("a", [40.0, 345.0])
def test_large_dilation_is_exact(name, a):
    """diag(e^a, e^-a, 1): log diag(a, -a, 0) (a = 345: entries 1e+-150)."""
    G = getattr(torchlie, name)
    X = torch.diag(torch.tensor([math.exp(a), math.exp(-a), 1.0], dtype=F64))
    L = G.hat(G.log(X))
    exact = torch.diag(torch.tensor([math.log(math.exp(a)), math.log(math.exp(-a)), 0.0], dtype=F64))
    assert torch.isfinite(L).all()
    assert (L - exact).abs().max() <= 4e-16 * a


def _ill_conditioned(c, seed, affine=False):
    """exp of a non-normal trace-free (or, affine, last-row-zero) L with off-diagonal entries of
    size c, in 60-digit mpmath, rounded: cond(X) from 1e3 (c = 10) to 1e8 (c = 300)."""
    rng = np.random.default_rng(seed)
    a, b = 0.5 * rng.standard_normal(2)
    if affine:
        U = np.array([[a, c * rng.standard_normal(), rng.standard_normal()], [0, b, rng.standard_normal()], [0, 0, 0]])
        Q = np.eye(3)
        Q[:2, :2] = np.linalg.qr(rng.standard_normal((2, 2)))[0]
    else:
        U = np.array([[a, c * rng.standard_normal(), rng.standard_normal()], [0, b, c * rng.standard_normal()],
                      [0, 0, -a - b]])
        Q = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    with mpmath.workdps(60):
        E = mpmath.expm(mpmath.matrix((Q @ U @ Q.T).tolist()))
        X = np.array([[float(E[i, j]) for j in range(3)] for i in range(3)])
    if affine:
        X[2] = [0.0, 0.0, 1.0]
    else:
        X /= np.cbrt(np.linalg.det(X))
    return X


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
@pytest.mark.parametrize("c", [10.0, 100.0, 300.0, 1000.0])
def test_ill_conditioned_at_least_as_accurate_as_scipy(name, c):
    """Every element at least as accurate as scipy's logm on it (docs/accuracy-log-sl3-aff2.md)."""
    G = getattr(torchlie, name)
    for seed in range(8):
        X = _ill_conditioned(c, seed, affine=name == "Aff2")
        ref = _algebra(G, _mp_log(X))
        ours, theirs = _rel(_log_matrix(G, X), ref), _rel(_algebra(G, _scipy_log(X)), ref)
        assert _at_least_as_accurate(ours, theirs, X), (seed, ours, theirs)


def _near_axis(delta, seed):
    """A complex eigenvalue pair 2 e^(+-i (pi - delta)) and 1/4, conjugated by a random
    well-conditioned matrix (non-normal)."""
    rng = np.random.default_rng(seed)
    th = math.pi - delta
    B = np.array([[2 * math.cos(th), -2 * math.sin(th), 0], [2 * math.sin(th), 2 * math.cos(th), 0], [0, 0, 0.25]])
    M = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    X = M @ B @ np.linalg.inv(M)
    return X / np.cbrt(np.linalg.det(X))


@pytest.mark.parametrize("delta", [1e-2, 1e-4, 1e-6])
def test_pair_near_the_negative_axis(delta):
    G = torchlie.SL3
    for seed in range(8):
        X = _near_axis(delta, seed)
        ref = _algebra(G, _mp_log(X))
        ours, theirs = _rel(_log_matrix(G, X), ref), _rel(_algebra(G, _scipy_log(X)), ref)
        assert _at_least_as_accurate(ours, theirs, X) if EXTENDED else ours <= max(16 * theirs, 1e-13), (seed, ours)


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_near_the_identity_at_least_as_accurate_as_scipy(name):
    """Near the identity (well-conditioned, nearly every element inside the series' domain): every
    element at least as accurate as scipy's or within the rounding of the result (outside the
    domain with extended precision; in double arithmetic within a small factor of scipy's error or
    of eps)."""
    G = getattr(torchlie, name)
    gens = G.generators(dtype=F64).numpy()
    rng = np.random.default_rng(4)
    for _ in range(100):
        X = scipy.linalg.expm(np.einsum("k,kij->ij", 0.15 * rng.standard_normal(G.dof), gens))
        ref = _algebra(G, _mp_log(X))
        ours, theirs = _rel(_log_matrix(G, X), ref), _rel(_algebra(G, _scipy_log(X)), ref)
        assert (ours <= max(theirs, 4 * _EPS)) if EXTENDED else (ours <= 8 * max(theirs, _EPS)), (ours, theirs)


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
@pytest.mark.parametrize("scale", [1e-12, 1e-9, 1e-6, 1e-3])
def test_very_near_the_identity_at_least_as_accurate_as_scipy(name, scale):
    """exp(scale randn), down to 1e-12 from the identity (the logarithm's entries far below the
    rounding of the input's): every element at least as accurate as scipy's logm or within the
    rounding of the result."""
    G = getattr(torchlie, name)
    gens = G.generators(dtype=F64).numpy()
    rng = np.random.default_rng(int(-math.log10(scale)))
    for _ in range(20):
        X = scipy.linalg.expm(np.einsum("k,kij->ij", scale * rng.standard_normal(G.dof), gens))
        ref = _algebra(G, _mp_log(X))
        ours, theirs = _rel(_log_matrix(G, X), ref), _rel(_algebra(G, _scipy_log(X)), ref)
        assert _at_least_as_accurate(ours, theirs, X), (scale, ours, theirs)


def _series_domain(X):
    """(||Z||_1, ||Z^4||_1^(1/2)) for Z = (X - I)(X + I)^-1: where the first is <= 2 and the second
    <= 0.6 the logarithm is the Gregory series in double on every platform
    (csrc/core/matrix_functions.h, logm3_gregory), elsewhere the Schur form."""
    eye = np.eye(3)
    Z = (X - eye) @ np.linalg.inv(X + eye)
    Z4 = np.linalg.matrix_power(Z, 4)
    return float(np.abs(Z).sum(0).max()), float(np.abs(Z4).sum(0).max() ** 0.5)


def _in_domain(z, r):
    """Whether (||Z||_1, ||Z^4||_1^(1/2)) of _series_domain lie in the series' domain."""
    return z <= 2 and r <= 0.6


def _random_nonnormal(name, rng):
    """exp(S D S^-1) with S unit upper triangular, entries up to 1000 (eigenvector condition up
    to ~1e6), and eigenvalues of D from 1e-3 to 1 in size."""
    c = 10 ** rng.uniform(0, 3)
    d = rng.standard_normal(3) * 10 ** rng.uniform(-3, 0)
    S = np.eye(3) + np.triu(rng.standard_normal((3, 3)) * c, 1)
    if name == "SL3":
        L = S @ np.diag(d - d.mean()) @ np.linalg.inv(S)
    else:  # the 2 x 2 block non-normal, a translation beside it
        L = np.zeros((3, 3))
        L[:2, :2] = S[:2, :2] @ np.diag(d[:2]) @ np.linalg.inv(S[:2, :2])
        L[:2, 2] = rng.standard_normal(2) * 10 ** rng.uniform(-2, 0)
    return scipy.linalg.expm(L)


def _nilpotent_heavy(name, rng):
    """exp(Q (D + N) Q^T): N strictly upper triangular with entries up to ~30, D small, Q a random
    rotation (for Aff2 of the 2 x 2 block): ||Z||_1 well above the series' rate ||Z^4||^(1/2)."""
    N = np.triu(rng.standard_normal((3, 3)) * 10 ** rng.uniform(-1, 1.5), 1)
    d = rng.standard_normal(3) * 10 ** rng.uniform(-3, -0.3)
    Q = np.eye(3)
    if name == "SL3":
        d -= d.mean()
        Q = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    else:
        d[2], N[2] = 0, 0
        Q[:2, :2] = np.linalg.qr(rng.standard_normal((2, 2)))[0]
    return scipy.linalg.expm(Q @ (np.diag(d) + N) @ Q.T)


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
@pytest.mark.parametrize("kind", ["exp(s randn)", "non-normal", "nilpotent-heavy"])
def test_series_domain_at_least_as_accurate_as_scipy(name, kind):
    """On both sides of the series' domain (||Z||_1 <= 2, ||Z^4||_1^(1/2) <= 0.6): inside it (double
    on every platform) every element at least as accurate as scipy's logm or within the rounding
    of the result, normal or strongly non-normal, including elements whose ||Z||_1 is far above
    the rate; outside it the Schur form's bound."""
    G = getattr(torchlie, name)
    gens = G.generators(dtype=F64).numpy()
    rng = np.random.default_rng(11)
    inside = outside = wide = 0
    for _ in range(150):
        if kind == "non-normal":
            X = _random_nonnormal(name, rng)
        elif kind == "nilpotent-heavy":
            X = _nilpotent_heavy(name, rng)
        else:
            s = rng.uniform(0.2, 1.2)
            X = scipy.linalg.expm(np.einsum("k,kij->ij", s * rng.standard_normal(G.dof), gens))
        z, r = _series_domain(X)
        ref = _algebra(G, _mp_log(X))
        ours, theirs = _rel(_log_matrix(G, X), ref), _rel(_algebra(G, _scipy_log(X)), ref)
        if _in_domain(z, r):
            inside += 1
            wide += z > 0.9
            assert ours <= max(theirs, 4 * _EPS), (z, r, ours, theirs)
        else:
            outside += 1
            assert _at_least_as_accurate(ours, theirs, X), (z, r, ours, theirs)
    assert inside >= 30 and outside >= 10 and wide >= 5, (inside, outside, wide)


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
@pytest.mark.parametrize("dtype", [F64, torch.float32], ids=["float64", "float32"])
def test_blocked_log_independent_of_neighbours(name, dtype):
    """The lane-wise series (and its derivative in the backward) runs each block of elements for
    its largest degree, skipping the steps above each element's own: an element's logarithm and
    log backward are bit for bit the same alone, in a shuffled batch and beside elements of other
    degrees or outside the series' domain (the Schur form, jr_inv)."""
    G = getattr(torchlie, name)
    gen = torch.Generator().manual_seed(5)
    scales = torch.tensor([1e-6, 0.05, 0.2, 0.4, 1.0, 3.0], dtype=F64).repeat_interleave(40)
    X = G.exp(torch.randn(240, G.dof, generator=gen, dtype=F64) * scales[:, None]).to(dtype)
    inside = [_in_domain(*_series_domain(x)) for x in X.double().numpy()]
    assert sum(inside) >= 100 and len(inside) - sum(inside) >= 40
    L = G.log(X)
    perm = torch.randperm(240, generator=gen)
    exact = dict(rtol=0, atol=0, equal_nan=True)  # (some elements of scale 3 have no real logarithm)
    torch.testing.assert_close(G.log(X[perm]), L[perm], **exact)
    for i in range(0, 240, 7):
        torch.testing.assert_close(G.log(X[i : i + 1]), L[i : i + 1], **exact)
    backward = getattr(torch.ops.torchlie, name.lower() + "_log_backward")
    gv = torch.randn(240, G.dof, generator=gen, dtype=F64).to(dtype)
    gX = backward(X, L, gv)
    torch.testing.assert_close(backward(X[perm], L[perm], gv[perm]), gX[perm], **exact)
    for i in range(0, 240, 7):
        torch.testing.assert_close(backward(X[i : i + 1], L[i : i + 1], gv[i : i + 1]), gX[i : i + 1], **exact)


def test_within_the_axis_tolerance_is_nan():
    """|arg - pi| below 1e-7: the sign of the computed imaginary part is rounding noise
    (a defective negative eigenvalue splits by ~1.5e-8), so no logarithm is returned."""
    v = torchlie.SL3.log(torch.as_tensor(_near_axis(1e-9, 0)))
    assert torch.isnan(v).all()


def test_random_elements_match_scipy_and_are_never_spuriously_nan():
    """SL3.exp(3 randn) elements (scipy's expm, float64): NaN only where numpy finds an eigenvalue
    within 1e-6 of the negative real axis; otherwise every element at least as accurate as scipy's
    logm (in double arithmetic: the worst error over the set at most scipy's worst)."""
    g = torch.Generator().manual_seed(3)
    G = torchlie.SL3
    V = 3 * torch.randn(120, 8, generator=g, dtype=F64)
    X = np.stack([scipy.linalg.expm(G.hat(v).numpy()) for v in V])
    L = G.hat(G.log(torch.as_tensor(X))).numpy()
    worst_ours = worst_scipy = 0.0
    for i in range(len(X)):
        ev = np.linalg.eigvals(X[i])
        near_axis = np.any((ev.real <= 0) & (np.abs(ev.imag) <= 1e-6 * np.abs(ev)))
        if np.isnan(L[i]).any():
            assert near_axis, ev
            continue
        assert not np.any((ev.real <= 0) & (np.abs(ev.imag) <= 1e-12 * np.abs(ev))), ev
        ref = _algebra(G, _mp_log(X[i]))
        ours, theirs = _rel(L[i], ref), _rel(_algebra(G, _scipy_log(X[i])), ref)
        if EXTENDED:
            assert ours <= max(theirs, 4 * _EPS), (i, ours, theirs)
        worst_ours, worst_scipy = max(worst_ours, ours), max(worst_scipy, theirs)
    assert worst_ours <= worst_scipy * 1.5, (worst_ours, worst_scipy)


def _log_backward_reference(G, X, gv):
    """gX = X^-T vee_star(jr_inv(v)^T gv) with jr_inv(v) from central differences of the 60-digit
    logarithm along the group, d/de vee(log(X exp(e G_k))), e = 1e-25."""
    gens = G.generators(dtype=F64).numpy()
    pinv = np.linalg.pinv(np.stack([g.reshape(-1) for g in gens], 1))
    with mpmath.workdps(60):
        Xm, eps = mpmath.matrix(X.tolist()), mpmath.mpf("1e-25")
        cols = []
        for g in gens:
            H = mpmath.matrix(g.tolist())
            D = (_mp_log_mp(Xm * mpmath.expm(eps * H)) - _mp_log_mp(Xm * mpmath.expm(-eps * H))) / (2 * eps)
            cols.append(pinv @ np.array([[float(mpmath.re(D[i, j])) for j in range(3)] for i in range(3)]).reshape(-1))
    w = np.stack(cols, 1).T @ gv
    W = sum(w[k] * gens[k] / (gens[k] ** 2).sum() for k in range(G.dof))
    return np.linalg.inv(X).T @ W


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_log_backward_matches_the_derivative_of_the_logarithm(name):
    """The C++ log backward against the derivative of a 60-digit logarithm, on random elements
    near and far from the identity and on nilpotent-dominated ones (||Z||_1 far above the series'
    rate): inside the series' domain (of X^T) the differentiated Gregory series, within a few eps
    of the largest entry; elsewhere jr_inv(v) (the inverse of the 8 x 8 / 6 x 6 series of ad_v),
    within its conditioning (errors up to ~4e-12 on this set)."""
    G = getattr(torchlie, name)
    gens = G.generators(dtype=F64).numpy()
    rng = np.random.default_rng(8)
    op = getattr(torch.ops.torchlie, name.lower() + "_log_backward")
    Xs = [scipy.linalg.expm(np.einsum("k,kij->ij", s * rng.standard_normal(G.dof), gens))
          for s in (1e-6, 0.05, 0.2, 0.4, 0.7, 1.0) for _ in range(5)]
    Xs += [_nilpotent_heavy(name, rng) for _ in range(10)]
    inside = wide = 0
    for X in Xs:
        z, r = _series_domain(X.T)
        inside += _in_domain(z, r)
        wide += _in_domain(z, r) and z > 0.9
        gv = rng.standard_normal(G.dof)
        ref = _log_backward_reference(G, X, gv)
        Xt = torch.as_tensor(X)[None]
        ours = op(Xt, G.log(Xt), torch.as_tensor(gv)[None])[0].numpy()
        bound = 1e-14 if _in_domain(z, r) else 1e-11
        assert np.abs(ours - ref).max() <= bound * np.abs(ref).max(), (z, r, np.abs(ours - ref).max() / np.abs(ref).max())
    assert inside >= 20 and wide >= 3 and len(Xs) - inside >= 3, (inside, wide)

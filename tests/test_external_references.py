"""Comparisons with external, independent implementations: OpenCV's Rodrigues (value and
Jacobian), kornia.geometry.liegroup (So3 / Se3), scipy.linalg.logm (SL3, Aff2)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchlie.testing as tlt
from conftest import (curated_params, exp_ref, expm_mp, gens, group, max_abs, max_rel, random_elements,
                      random_tangents)

F64 = torch.float64

cv2 = pytest.importorskip("cv2")


def _so3_vectors():
    g = torch.Generator().manual_seed(123)
    out = []
    for th in [1e-8, 1e-5, 1e-3, 0.1, 0.7, 1.5, 2.5, 3.0, math.pi - 1e-6]:
        ax = torch.randn(3, dtype=F64, generator=g)
        out.append(pytest.param(th * ax / ax.norm(), id=f"theta={th:.3g}"))
    return out


@pytest.mark.parametrize("r", _so3_vectors())
def test_so3_exp_and_jacobian_vs_cv2_rodrigues(r):
    G = group("SO3")
    R_cv, J_cv = cv2.Rodrigues(r.numpy().reshape(3, 1))
    R = G.exp(r[None])[0]
    assert max_abs(R, torch.from_numpy(R_cv)) <= 1e-15 * 4, "SO3.exp vs cv2.Rodrigues"
    # J_cv is 3x9: row i = d vec_rowmajor(R) / d r_i
    J = torch.autograd.functional.jacobian(lambda v: G.exp(v[None])[0], r)  # (3,3,3)
    J = J.reshape(9, 3).T
    theta = float(r.norm())
    # OpenCV switches to a first-order expansion for tiny angles: compare where it is exact
    tol = 1e-12 if theta >= 1e-3 else 1e-8
    err = max_abs(J, torch.from_numpy(J_cv))
    assert err <= tol, f"d SO3.exp / dr vs cv2 Jacobian at theta={theta:.3g}: {err:.3g}"
    # and both against the definition (autograd of matrix_exp)
    Jm = torch.autograd.functional.jacobian(lambda v: exp_ref("SO3", v), r).reshape(9, 3).T
    assert max_abs(J, Jm) <= 1e-12


@pytest.mark.parametrize("r", [p for p in _so3_vectors()
                               if 1e-3 <= float(p.values[0].norm()) <= 3.0])
def test_so3_log_and_jacobian_vs_cv2_rodrigues(r):
    # (OpenCV's inverse Rodrigues returns 0 below ~1e-5 rad and loses accuracy near pi,
    # so it is only used as a reference on [1e-3, 3].)
    G = group("SO3")
    R = expm_mp("SO3", r)
    r_cv, J_cv = cv2.Rodrigues(R.numpy())  # J_cv: (9, 3), d r / d vec(R)
    out = G.log(R[None])[0]
    # OpenCV's own error grows like eps / theta (its acos-based formula)
    theta = float(r.norm())
    tol = 1e-13 + 1e-15 / theta
    assert max_abs(out, torch.from_numpy(r_cv[:, 0])) <= tol
    # along the group: d log(exp(delta) R) / d delta = J_cv^T vec(G_i R)
    Gs = gens("SO3")
    D = torch.stack([(Gs[i] @ R).reshape(9) for i in range(3)], dim=1)  # (9,3)
    ref = torch.from_numpy(J_cv).T @ D
    J = tlt.analytic_jacobian(G.log, R, G)
    # (OpenCV's Jacobian error grows like eps / theta^2)
    assert max_abs(J, ref) <= 1e-11 + 1e-15 / theta**2, f"d log along group vs cv2: {max_abs(J, ref):.3g}"


# --------------------------------------------------------------------------------------
# kornia
# --------------------------------------------------------------------------------------
kornia_lie = pytest.importorskip("kornia.geometry.liegroup")

# Mapping of tangent conventions. kornia Se3: v = [upsilon (translation), omega (rotation)]
# with hat(v) = [omega_x, upsilon; 0, 0], which is eq 118's (u, w) ordering; kornia So3:
# hat(w) = w_x (eq 98). So the index maps are the identity; test_kornia_convention checks it.
KORNIA_PERM = {"SO3": [0, 1, 2], "SE3": [0, 1, 2, 3, 4, 5]}


def _kornia(name):
    return kornia_lie.So3 if name == "SO3" else kornia_lie.Se3


@pytest.mark.parametrize("name", ["SO3", "SE3"])
def test_kornia_convention(name):
    v = random_tangents(name, 4, scale=0.8, seed=1)
    M = _kornia(name).exp(v[:, KORNIA_PERM[name]]).matrix().detach()
    torch.testing.assert_close(M, exp_ref(name, v), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name,label,v", curated_params(["SO3", "SE3"]))
def test_exp_log_vs_kornia(name, label, v):
    G = group(name)
    K = _kornia(name)
    perm = KORNIA_PERM[name]
    Mk = K.exp(v[None, perm]).matrix().detach()[0]
    X = G.exp(v[None])[0]
    err = max_rel(X, Mk)
    assert err <= 1e-12, f"{name}.exp({label}) vs kornia: rel err {err:.3g}"
    Xr = expm_mp(name, v)
    lk = K.from_matrix(Xr[None]).log().detach()[0]
    lo = G.log(Xr[None])[0]
    tol = (1e-11 if "pi" in label else 1e-12) * (1 + float(v.norm()))
    err = max_abs(lo[perm], lk)
    assert err <= tol, f"{name}.log({label}) vs kornia: abs err {err:.3g}"


@pytest.mark.parametrize("name", ["SO3", "SE3"])
def test_adjoint_and_inverse_vs_kornia(name):
    G = group(name)
    K = _kornia(name)
    X = random_elements(name, 5, scale=0.9, seed=3)
    k = K.from_matrix(X)
    torch.testing.assert_close(G.adjoint(X), k.adjoint().detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(G.inv(X), k.inverse().matrix().detach(), rtol=1e-12, atol=1e-12)
    p = torch.randn(5, 3, dtype=F64, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(G.act(X, p), (k * p).detach(), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------
# scipy logm for the groups without a closed form
# --------------------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:logm result may be inaccurate")
@pytest.mark.parametrize("name,label,v", curated_params(["SL3", "Aff2"]))
def test_log_vs_scipy_logm(name, label, v):
    import scipy.linalg

    G = group(name)
    X = expm_mp(name, v)
    L = scipy.linalg.logm(X.numpy())
    assert not np.iscomplexobj(L) or np.abs(L.imag).max() < 1e-12
    L = torch.from_numpy(np.real(L).copy())
    got = G.hat(G.log(X[None]))[0]
    err = max_abs(got, L)
    tol = 1e-11 * (1 + float(L.abs().max()))
    assert err <= tol, f"{name}.log({label}) vs scipy logm: abs err {err:.3g}"


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_log_vs_scipy_logm_random(name):
    import scipy.linalg

    G = group(name)
    X = random_elements(name, 10, scale=0.9, seed=7)
    out = G.hat(G.log(X))
    for b in range(X.shape[0]):
        L = np.real(scipy.linalg.logm(X[b].numpy()))
        assert np.abs(out[b].numpy() - L).max() <= 1e-11 * (1 + np.abs(L).max())


def _negative_eig_sl3():
    # no real logarithm: distinct negative real eigenvalues -2, -1/2 (det = 1)
    rng = np.random.RandomState(0)
    out = []
    for _ in range(3):
        P = rng.randn(3, 3)
        H = P @ np.diag([-2.0, -0.5, 1.0]) @ np.linalg.inv(P)
        out.append(H)
    out.append(np.diag([-3.0, -1.0 / 3.0, 1.0]))
    return torch.tensor(np.stack(out), dtype=F64)


def test_sl3_log_nan_for_negative_real_eigenvalues():
    G = group("SL3")
    H = _negative_eig_sl3()
    assert np.allclose(np.linalg.det(H.numpy()), 1.0)
    good = random_elements("SL3", 2, seed=2)
    batch = torch.cat([good[:1], H, good[1:]])
    out = G.log(batch)
    assert out.shape == (batch.shape[0], 8)
    bad = out[1:-1]
    assert torch.isnan(bad).any(dim=-1).all(), (
        f"SL3.log of matrices without a real logarithm must be NaN, got {bad.tolist()}")
    # the well-defined elements are unaffected
    assert torch.isfinite(out[0]).all() and torch.isfinite(out[-1]).all()
    torch.testing.assert_close(exp_ref("SL3", out[[0, -1]]), good, rtol=1e-11, atol=1e-11)

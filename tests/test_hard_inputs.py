"""Hard inputs: non-finite entries and matrices without a real principal logarithm.

* NaN or +-Inf in one entry of one batch element: the output of that element is non-finite
  (whenever the op depends on that entry at all, see ``_depends``), and every other element is
  bit-for-bit the output of the clean run; also for the gradients of the clean elements.
* SL3 / Aff2 log of a matrix without a real principal logarithm (a real negative eigenvalue)
  is NaN, never a wrong finite answer; and for a sample of arbitrary matrices log is either
  NaN or a logarithm (exp(log X) == X).
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

import torchlie
from conftest import (API_ARGS, DIMS, GROUP_NAMES, ROT, SCALE, TRANS, api_ops, expm_mp, group, jl_inv_mp, method,
                      op_params)

B = 4          # batch size of the poisoning tests
BAD_INDEX = 1  # the poisoned batch element
CLEAN = [i for i in range(B) if i != BAD_INDEX]


def _env_keys(op):
    """The inputs of op (conftest's table) by their names in _inputs: v tangent, X / Y first and
    second element, p Euclidean point, ph homogeneous point."""
    keys = {"tangent": "v", "point": "p", "hpoint": "ph"}
    return tuple(("X", "Y")[i] if kind == "element" else keys[kind] for i, kind in enumerate(API_ARGS[op]))


# the ops that dispatch one registered op, with Euclidean and homogeneous points
OPS = {op: _env_keys(op) for op in api_ops(derived=False)}
BADS = {"nan": float("nan"), "+inf": float("inf"), "-inf": float("-inf")}
_fn = method


def _inputs(name, seed=0, batch=B, dtype=torch.float64):
    G = group(name)
    k, n, d = G.dof, G.matrix_size, G.point_dim
    g = torch.Generator().manual_seed(seed + 7 * GROUP_NAMES.index(name))
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    env = {
        "v": 0.4 * r(batch, k),
        "X": G.exp(0.4 * r(batch, k)),
        "Y": G.exp(0.4 * r(batch, k)),
        "p": 0.3 * r(batch, d),
        "ph": r(batch, n),
    }
    return {key: t.to(dtype) for key, t in env.items()}


def _call(G, op, env, args, replace=None):
    a = [env[x] for x in args]
    if replace is not None:
        i, t = replace
        a[i] = t
    return _fn(G, op)(*a)


def _depends(G, op, env, args, ai, pos, at=BAD_INDEX):
    """Whether the op's output for element `at` changes when that entry moves (by two finite
    perturbations): an op that does not read an entry (SO2.adjoint is identically 1) need
    not propagate a NaN placed there."""
    clean = _call(G, op, env, args)[at]
    for delta in (0.1, -0.37):
        t = env[args[ai]].clone()
        t[(at,) + pos] += delta
        if not torch.equal(_call(G, op, env, args, (ai, t))[at], clean):
            return True
    return False


def _cases():
    return op_params(OPS)  # (SO2/SO3: points are already homogeneous, no _h variant)


def _entries(t):
    return list(itertools.product(*[range(s) for s in t.shape[1:]]))


@pytest.mark.parametrize("bad", list(BADS), ids=list(BADS))
@pytest.mark.parametrize("name,op", _cases())
def test_nonfinite_entry_is_isolated(name, op, bad):
    """Poison each entry of each argument of one batch element in turn."""
    G = group(name)
    env = _inputs(name)
    args = OPS[op]
    clean = _call(G, op, env, args)
    problems = []
    for ai, a in enumerate(args):
        for pos in _entries(env[a]):
            t = env[a].clone()
            t[(BAD_INDEX,) + pos] = BADS[bad]
            out = _call(G, op, env, args, (ai, t))
            assert out.shape == clean.shape
            if not torch.equal(out[CLEAN], clean[CLEAN]):
                problems.append(f"{a}{list(pos)}={bad}: the clean elements changed")
            if torch.isfinite(out[BAD_INDEX]).all() and _depends(G, op, env, args, ai, pos):
                problems.append(f"{a}{list(pos)}={bad}: finite output {out[BAD_INDEX].flatten().tolist()}")
    assert not problems, f"{name}.{op}: " + "; ".join(problems)


@pytest.mark.parametrize("name,op", _cases())
def test_nonfinite_entry_does_not_leak_into_other_gradients(name, op):
    """Gradients of the clean elements are those of the clean run (NaN in the first entry of
    each argument of one element; both the C++ backward and its batching are exercised)."""
    G = group(name)
    env = _inputs(name)
    args = OPS[op]

    def grads(replace=None):
        a = [env[x].clone().requires_grad_(True) for x in args]
        if replace is not None:
            i, t = replace
            a[i] = t.clone().requires_grad_(True)
        out = _fn(G, op)(*a)
        w = torch.linspace(0.5, 1.5, out.numel(), dtype=out.dtype).reshape(out.shape)
        return torch.autograd.grad((out * w).sum(), a)

    clean = grads()
    for ai, a in enumerate(args):
        t = env[a].clone()
        t[(BAD_INDEX,) + (0,) * (t.dim() - 1)] = float("nan")
        got = grads((ai, t))
        for j, (gc, gg) in enumerate(zip(clean, got)):
            assert torch.equal(gg[CLEAN], gc[CLEAN]), f"{name}.{op}: NaN in {a} changed the gradient of arg {j}"


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_whole_nonfinite_element_is_isolated(name):
    """A whole element of NaN (and of Inf) between clean ones, for exp and log."""
    G = group(name)
    env = _inputs(name)
    for bad in BADS.values():
        v = env["v"].clone()
        v[BAD_INDEX] = bad
        X = G.exp(v)
        assert not torch.isfinite(X[BAD_INDEX]).all()
        assert torch.equal(X[CLEAN], G.exp(env["v"])[CLEAN])
        Xb = env["X"].clone()
        Xb[BAD_INDEX] = bad
        w = G.log(Xb)
        assert not torch.isfinite(w[BAD_INDEX]).all()
        assert torch.equal(w[CLEAN], G.log(env["X"])[CLEAN])


# ------------------------------------------------------------------------------------------
# SL3 / Aff2 log without a real principal logarithm
# ------------------------------------------------------------------------------------------
def _random_conjugator(n, seed):
    g = torch.Generator().manual_seed(seed)
    while True:
        P = torch.randn(n, n, generator=g, dtype=torch.float64)
        if abs(float(torch.linalg.det(P))) > 0.3 and torch.linalg.cond(P) < 30:
            return P


def _sl3_no_log_cases():
    out = []
    for seed in range(4):
        P = _random_conjugator(3, 100 + seed)
        for label, D in (("diag(-1,-1,1)", [-1.0, -1.0, 1.0]), ("diag(-2,-0.5,1)", [-2.0, -0.5, 1.0]),
                         ("diag(-3,-1,1/3)", [-3.0, -1.0, 1.0 / 3.0])):
            X = P @ torch.diag(torch.tensor(D, dtype=torch.float64)) @ torch.linalg.inv(P)
            X = X / torch.linalg.det(X).abs() ** (1.0 / 3)
            out.append(pytest.param(X, id=f"{label}-seed{seed}"))
    # a Jordan block with eigenvalue -1 (defective): [[-1, 1, 0], [0, -1, 0], [0, 0, 1]]
    J = torch.tensor([[-1.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    P = _random_conjugator(3, 7)
    out.append(pytest.param(P @ J @ torch.linalg.inv(P), id="jordan(-1)"))
    return out


@pytest.mark.parametrize("X", _sl3_no_log_cases())
def test_sl3_log_without_real_principal_log_is_nan(X):
    G = group("SL3")
    assert abs(float(torch.linalg.det(X)) - 1) < 1e-12
    batch = torch.stack([G.exp(torch.full((8,), 0.1, dtype=torch.float64)), X])
    v = G.log(batch)
    assert torch.isfinite(v[0]).all()
    assert torch.isnan(v[1]).all(), f"SL3.log returned {v[1].tolist()} for a matrix with negative eigenvalues"
    # the float32 path and the autograd path agree
    assert torch.isnan(G.log(X.float())).all()
    assert torch.isnan(G.log(X.clone().requires_grad_(True))).all()


def _aff2_no_log_cases():
    out = []
    t = torch.tensor([0.7, -1.2], dtype=torch.float64)
    for label, A in (("-I", -torch.eye(2, dtype=torch.float64)),
                     ("-2I", -2 * torch.eye(2, dtype=torch.float64)),
                     ("diag(-2,-0.5)", torch.diag(torch.tensor([-2.0, -0.5], dtype=torch.float64)))):
        for seed in range(3):
            P = _random_conjugator(2, 200 + seed)
            L = P @ A @ torch.linalg.inv(P)
            X = torch.eye(3, dtype=torch.float64)
            X[:2, :2] = L
            X[:2, 2] = t
            out.append(pytest.param(X, id=f"{label}-seed{seed}"))
    return out


@pytest.mark.parametrize("X", _aff2_no_log_cases())
def test_aff2_log_without_real_principal_log_is_nan(X):
    G = group("Aff2")
    assert float(torch.linalg.det(X[:2, :2])) > 0  # a valid Aff2 element (det > 0)
    v = G.log(X)
    assert torch.isnan(v).all(), f"Aff2.log returned {v.tolist()} for linear block {X[:2, :2].tolist()}"
    assert torch.isnan(G.log(X.float())).all()
    assert torch.isnan(G.log(X.clone().requires_grad_(True))).all()


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_log_is_nan_or_a_logarithm(name):
    """Random matrices of the group (many with negative or complex eigenvalues): log is all
    NaN exactly when numpy finds a real eigenvalue <= 0 (clear cases only), otherwise
    exp(log(X)) reproduces X: never a wrong finite answer."""
    G = group(name)
    g = torch.Generator().manual_seed(5)
    M = torch.randn(400, 3, 3, generator=g, dtype=torch.float64)
    if name == "SL3":
        d = torch.linalg.det(M)
        M = M * (d.sign() / d.abs() ** (1.0 / 3))[:, None, None]  # det +1
    else:
        M[:, 2, :] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        d = torch.linalg.det(M[:, :2, :2])
        M[d < 0, :, 0] *= -1  # det of the linear block > 0
    v = G.log(M)
    ev = np.linalg.eigvals(M.numpy())
    nan_rows = torch.isnan(v).all(-1)
    assert torch.equal(nan_rows, torch.isnan(v).any(-1)), "log is partly NaN"
    n_nan = 0
    for i in range(M.shape[0]):
        e = ev[i]
        real = np.abs(e.imag) <= 1e-9 * np.abs(e)
        clearly_bad = bool(np.any(real & (e.real < -1e-6)))
        clearly_ok = not np.any((e.real < 0) & (np.abs(e.imag) < 1e-4 * np.abs(e)))
        if nan_rows[i]:
            n_nan += 1
            assert not clearly_ok, f"{name}.log is NaN for a matrix with eigenvalues {e} (it has a principal log)"
        else:
            assert not clearly_bad, f"{name}.log returned {v[i].tolist()} for eigenvalues {e} (no real log)"
            back = G.exp(v[i])
            err = ((back - M[i]).abs() / M[i].abs().clamp_min(1)).max().item()
            cond = float(np.linalg.cond(M[i].numpy()))
            assert err < 1e-10 * cond, f"{name}: exp(log X) != X (err {err:.2e}) for eigenvalues {e}"
    assert n_nan > 20  # the sample does contain matrices without a principal log


def test_near_boundary_principal_log_is_finite_and_right():
    """Complex pairs close to the negative axis (rotation angle pi - 1e-6) do have a principal
    logarithm: Aff2/SL3 return it (not NaN)."""
    for name in ("Aff2", "SL3"):
        G = group(name)
        k = G.dof
        v = torch.zeros(k, dtype=torch.float64)
        v[2] = math.pi - 1e-6  # the rotation generator
        v[0], v[1] = 0.3, -0.2
        X = G.exp(v)
        w = G.log(X)
        assert torch.isfinite(w).all(), f"{name}.log({v.tolist()}) = {w.tolist()}"
        assert (w - v).abs().max() < 1e-7, (name, w.tolist())


# ------------------------------------------------------------------------------------------
# Non-finite elements across the generic loop's runs (it tests the inputs of 32 elements at a
# time for float64, 8 for float32, and an element only when its run holds a non-finite entry)
# ------------------------------------------------------------------------------------------
LONG_B = 100
RUN_EDGES = [0, 7, 8, 31, 32, 33, 63, 64, 99]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("op", ["compose", "act", "inv", "adjoint_apply", "act_jacobian"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_nonfinite_isolated_across_runs(name, op, dtype):
    G = group(name)
    env = _inputs(name, seed=11, batch=LONG_B, dtype=dtype)
    args = OPS[op]
    clean = _call(G, op, env, args)
    for bad_at in RUN_EDGES:
        for ai, a in enumerate(args):
            t = env[a].clone()
            t[(bad_at,) + (0,) * (t.dim() - 1)] = float("nan")
            out = _call(G, op, env, args, (ai, t))
            others = [i for i in range(LONG_B) if i != bad_at]
            assert torch.equal(out[others], clean[others]), f"{name}.{op}: NaN at {bad_at} in {a} moved other elements"
            if _depends(G, op, env, args, ai, (0,) * (t.dim() - 1), at=bad_at):
                assert not torch.isfinite(out[bad_at]).all(), f"{name}.{op}: NaN at {bad_at} in {a} gave a finite output"


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_products_nonfinite_from_outputs(name, dtype):
    """compose, its backward and the inverse's backward test their outputs for non-finite entries
    (batch/loop.h, NonFiniteFromOutputs) and only then their inputs: a NaN or Inf anywhere in an
    input element, the constant last row included, makes that element all NaN and leaves the
    others bit for bit; finite inputs whose product overflows keep the overflow's Inf (not NaN)."""
    G = group(name)
    n = G.matrix_size
    gen = torch.Generator().manual_seed(5)
    X = G.exp(0.3 * torch.randn(70, G.dof, generator=gen, dtype=torch.float64)).to(dtype)
    Y = G.exp(0.3 * torch.randn(70, G.dof, generator=gen, dtype=torch.float64)).to(dtype)
    g = torch.randn(70, n, n, generator=gen, dtype=dtype)
    ops = torch.ops.torchlie
    comp, back = getattr(ops, f"{name.lower()}_compose"), getattr(ops, f"{name.lower()}_compose_backward")
    clean, (cgX, cgY) = comp(X, Y), back(X, Y, g)
    Xb, Yb, gb = X.clone(), Y.clone(), g.clone()
    Xb[3, n - 1, 0] = float("nan")  # the last row: constant for most groups, still an input entry
    Xb[33, 0, 0] = float("inf")
    Yb[64, n - 1, n - 1] = float("-inf")
    gb[40, 1, 0] = float("nan")
    huge = 1e300 if dtype == torch.float64 else 1e37
    Xb[50], Yb[50] = X[50] * 0 + huge, Y[50] * 0 + huge  # finite entries whose products overflow
    out, (gX, gY) = comp(Xb, Yb), back(Xb, Yb, gb)
    inv_back = getattr(ops, f"{name.lower()}_inv_backward")
    ci, gi = inv_back(Y, g), inv_back(Yb, gb)  # (Y standing for an inverse)
    checks = ((out, clean, {3, 33, 64}), (gX, cgX, {3, 33, 40, 64}), (gY, cgY, {3, 33, 40, 64}), (gi, ci, {40, 64}))
    for o, c, bad in checks:
        for i in range(70):
            if i in bad:
                assert bool(torch.isnan(o[i]).all()), (i, o[i])
            elif i == 50:  # (g Y^T and X^T g stay finite; Y^T g Y^T overflows)
                assert bool(torch.isinf(o[i]).any()) == (o is out or o is gi) and not bool(torch.isnan(o[i]).any()), o[i]
            else:
                assert torch.equal(o[i], c[i]), i

# exp, log and their backward run as block functions over 64 elements at a time, each block's
# operands tested for non-finite entries as a whole first and element by element only then
BLOCK_B = 130
BLOCK_EDGES = [0, 3, 4, 7, 8, 31, 63, 64, 65, 127, 128, 129]


@pytest.mark.parametrize("bad", list(BADS), ids=list(BADS))
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("op", ["exp", "log"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_nonfinite_isolated_in_block_functions(name, op, dtype, bad):
    """A non-finite entry at any position of a block (first and last lane, either side of a block
    edge, the tail): that element's value and gradient are non-finite, every other element's are
    bit for bit those of the clean run; also for a non-finite upstream gradient."""
    G = group(name)
    env = _inputs(name, seed=3, batch=BLOCK_B, dtype=dtype)
    x0 = env[OPS[op][0]]
    fn = getattr(G, op)
    out0 = fn(x0)
    w0 = torch.linspace(0.5, 1.5, out0.numel(), dtype=dtype).reshape(out0.shape)

    def run(x, w):
        x = x.clone().requires_grad_(True)
        out = fn(x)
        (gx,) = torch.autograd.grad(out, x, grad_outputs=w)
        return out.detach(), gx

    clean_out, clean_g = run(x0, w0)
    for at in BLOCK_EDGES:
        others = [i for i in range(BLOCK_B) if i != at]
        for k in sorted({0, x0[at].numel() - 1, at % x0[at].numel()}):
            x = x0.clone()
            x[at].view(-1)[k] = BADS[bad]
            out, gx = run(x, w0)
            assert torch.equal(out[others], clean_out[others]), (name, op, at, k)
            assert torch.equal(gx[others], clean_g[others]), (name, op, at, k)
            assert not torch.isfinite(gx[at]).all(), (name, op, at, k)
            if _depends(G, op, {"x": x0}, ("x",), 0, tuple(divmod(k, x0.shape[-1])) if x0.dim() == 3 else (k,),
                        at=at):
                assert not torch.isfinite(out[at]).all(), (name, op, at, k)
        w = w0.clone()
        w[at].view(-1)[0] = BADS[bad]
        out, gx = run(x0, w)
        assert torch.equal(gx[others], clean_g[others]), (name, op, at, "upstream")
        assert not torch.isfinite(gx[at]).all(), (name, op, at, "upstream")


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_nonfinite_in_broadcast_operand(name, dtype):
    """A broadcast operand (one element against LONG_B points) is tested per element: a NaN
    point poisons only its output, a NaN in the shared element poisons all of them."""
    G = group(name)
    g = torch.Generator().manual_seed(5 + GROUP_NAMES.index(name))
    X = G.exp(0.4 * torch.randn(1, G.dof, generator=g, dtype=torch.float64)).to(dtype)
    p = (0.3 * torch.randn(LONG_B, G.point_dim, generator=g, dtype=torch.float64)).to(dtype)
    clean = G.act(X, p)
    assert torch.equal(clean, G.act(X.expand(LONG_B, -1, -1).contiguous(), p))
    for bad_at in RUN_EDGES:
        q = p.clone()
        q[bad_at, 0] = float("nan")
        out = G.act(X, q)
        others = [i for i in range(LONG_B) if i != bad_at]
        assert torch.equal(out[others], clean[others])
        assert torch.isnan(out[bad_at]).all()
    Xb = X.clone()
    Xb[0, 0, 0] = float("inf")
    assert torch.isnan(G.act(Xb, p)).all()


# --------------------------------------------------------------------------------------
# Sim2 / Sim3 at large dilations: lambda down to -709.7, where e^-lambda ~ 1e308 is still a
# finite float64 and so is every entry of exp(v) (translation ~ e^-lambda / |lambda|)
# --------------------------------------------------------------------------------------
LARGE_DILATIONS = [-690.5, -703.5, -705.0, -708.0, -709.5, -709.7]


def _dilation_tangent(name, lam, theta):
    v = torch.zeros(DIMS[name][0], dtype=torch.float64)
    v[TRANS[name]] = torch.tensor([1.0, -0.5, 0.25][: len(TRANS[name])], dtype=torch.float64)
    axis = [0.6, 0.0, 0.8] if len(ROT[name]) == 3 else [1.0]
    v[ROT[name]] = theta * torch.tensor(axis, dtype=torch.float64)
    v[SCALE[name]] = lam
    return v


@pytest.mark.parametrize("name", ["Sim2", "Sim3"])
@pytest.mark.parametrize("theta", [0.5, 1.0, 2.0, 3.0])
def test_sim_exp_and_log_finite_at_large_dilations(name, theta):
    """exp of lambda in [-709.7, -690] against the 40-digit mpmath matrix exponential of alg(v):
    finite and within rounding (the translation column relative to its largest entry, the
    rotation block absolutely, the corner relatively); log(exp(v)) returns v; the reference
    path agrees; the gradients are finite."""
    G = group(name)
    for lam in LARGE_DILATIONS:
        v = _dilation_tangent(name, lam, theta)
        X = G.exp(v)
        E = expm_mp(name, v)
        assert torch.isfinite(X).all(), (name, lam, theta)
        t, te = X[:-1, -1], E[:-1, -1]
        assert ((t - te).abs().max() / te.abs().max()).item() < 1e-13, (name, lam, theta, t, te)
        assert (X[:-1, :-1] - E[:-1, :-1]).abs().max().item() < 1e-14
        assert abs(X[-1, -1].item() / E[-1, -1].item() - 1) < 1e-13
        assert (X[-1, :-1] == 0).all()
        Xr = torchlie.reference.exp(G.info, v)
        assert ((Xr[:-1, -1] - te).abs().max() / te.abs().max()).item() < 1e-13
        w = G.log(X)
        assert torch.isfinite(w).all(), (name, lam, theta, w)
        assert (w - v).abs().max().item() < 1e-12 * max(1.0, abs(lam)), (name, lam, theta, w, v)
        vg = v.clone().requires_grad_()
        # weights scaled so the loss itself stays finite: its gradient is then finite too
        (G.exp(vg)[:-1, -1] * 1e-300).sum().backward()
        assert torch.isfinite(vg.grad).all(), (name, lam, theta, vg.grad)
        Xg = X.clone().requires_grad_()
        G.log(Xg).sum().backward()
        assert torch.isfinite(Xg.grad).all(), (name, lam, theta, Xg.grad)
        for jac in (G.jl, G.jr, G.jl_inv, G.jr_inv):
            assert torch.isfinite(jac(v)).all(), (name, lam, theta, jac)
        # jl jl^-1 = I with the blocks scaled to comparable size
        assert (G.jl(v) @ G.jl_inv(v) - torch.eye(v.shape[-1], dtype=v.dtype)).abs().max() < 1e-9


POLE_CASES = [(name, lam) for name in ("SE2", "Sim2", "SO3", "SE3", "Sim3")
              for lam in ((0.0, 0.3) if name in SCALE else (0.0,))]


@pytest.mark.parametrize("name,lam", POLE_CASES)
@pytest.mark.parametrize("op", ["jl_inv", "jr_inv"])
def test_jacobian_inverse_at_the_pole_two_pi(name, op, lam):
    """At rotation angle float(2 pi) (one rounding away from the pole of jl^-1), for every group
    with a rotation, with and without a dilation: the exact inverse of the Jacobian at the rounded
    input (60-digit mpmath), finite (and large on the pole), with a finite gradient. The closed forms (SE2, SO3,
    SE3) are also the reference path's formulas, so the two paths agree there; Sim2's and Sim3's
    reference path inverts phi(ad_v) numerically and agrees only to the conditioning (~1e16)."""
    G = group(name)
    v = torch.zeros(G.dof, dtype=torch.float64)
    v[ROT[name][0]] = 2 * math.pi
    if name in TRANS:
        v[TRANS[name][0]] = 0.3
    if lam:
        v[SCALE[name]] = lam
    vg = v.clone().requires_grad_()
    J = _fn(G, op)(vg)
    Jmp = jl_inv_mp(name, v if op == "jl_inv" else -v)
    assert torch.isfinite(J).all()
    if lam == 0:  # on the pole (with a dilation Sim2 has none; Sim3 keeps its rotation block's)
        assert J.abs().max() > 1e15
    # measured: <= 5.7e-16 relative to the largest entry (the closed forms evaluate the pole's
    # small factor, sin(theta), to its rounding)
    assert ((J.detach() - Jmp).abs().max() / Jmp.abs().max()).item() < 1e-13
    if name in ("SE2", "SO3", "SE3"):
        Jref = getattr(torchlie.reference, op)(G.info, v)
        assert ((J.detach() - Jref).abs().max() / Jref.abs().max()).item() < 1e-12
    J.sum().backward()
    assert torch.isfinite(vg.grad).all()

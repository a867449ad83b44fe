"""Accuracy against 40-digit mpmath references (a fast subset of benchmarks/accuracy.py).

Sweeps of the rotation angle theta in {0, 1e-15, ..., pi - 1e-8, pi} (plus points either side of
the C++ series/closed-form switch theta^2 = 1, |lambda| = 1) along one or two directions per
group; Sim2/Sim3 also sweep lambda (both signs); Aff2/SL3 sweep the tangent norm.
Error = max over entries |got - ref| / max(1, |ref|).

Targets:
* exp: float64 <= 4e-15 at every sweep point; float32 <= 6e-7 (the float32 result of the
  float32-rounded input against the mpmath value of that rounded input);
* log (float64): input X = mpmath expm(hat(v)) correctly rounded, error against v (or, at theta
  = pi, the other exact logarithm) <= 1e-12 + 2e-15 / (pi - theta): the second term is the
  conditioning of the axis of a rounded rotation near pi;
* jl, jr, jl_inv, jr_inv (float64): <= 1e-12; float32: <= 6e-7;
* act: float64 <= 4e-15, float32 <= 6e-7;
* values and gradients (torch.autograd.grad of a weighted sum) finite at every sweep point,
  including exactly 0 and exactly pi; log at pi returns the angle pi, with a finite gradient.
"""
from __future__ import annotations

import importlib.util
import math
import os

import mpmath
import numpy as np
import pytest
import torch

from conftest import API_ARGS, GROUP_NAMES, SLOW, api_ops, call, group, slow_params

_BENCH = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "benchmarks", "accuracy.py")
_spec = importlib.util.spec_from_file_location("torchlie_benchmarks_accuracy", _BENCH)
acc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(acc)

THETAS = sorted(set(acc.THETAS + [1.0 - 1e-9, 1.0 + 1e-9]))  # both sides of theta^2 = 1
NDIRS = 2  # directions per group (SO2: +-theta)

EXP64, EXP32 = 4e-15, 6e-7
JAC64, JAC32 = 1e-12, 6e-7
ACT64, ACT32 = 4e-15, 6e-7

REFS = acc.Refs()  # mpmath results shared by the tests of this module


def _points(name):
    """The theta (or norm) sweep along NDIRS directions; for Sim2/Sim3 also the lambda sweep
    at theta = 0.3 (both signs), with lambda either side of |lambda| = 1 added."""
    pts = [p for p in acc.sweep(name, NDIRS, THETAS) if p.sweep != "lambda" or p.direction == 1]
    if name in acc.LAMBDA:
        extra = []
        for p in pts:
            if p.sweep == "lambda" and p.lam == 1.0:
                for lam in (1.0 - 1e-9, 1.0 + 1e-9, -1.0 + 1e-9, -1.0 - 1e-9):
                    v = p.v.copy()
                    v[acc.LAMBDA[name]] = lam
                    extra.append(acc.Point(name, "lambda", p.theta, lam, p.direction, v))
        pts = pts + extra
    return pts


_POINTS = {}


def points(name):
    if name not in _POINTS:
        _POINTS[name] = _points(name)
    return _POINTS[name]


def _report(name, pts, errs, bound):
    bound = np.broadcast_to(np.asarray(bound, dtype=float), errs.shape)
    bad = [f"{pts[i].label()}: {errs[i]:.2e} > {bound[i]:.1e}" for i in range(len(pts)) if not errs[i] <= bound[i]]
    return f"{name}: {len(bad)} of {len(pts)} points over the bound: " + "; ".join(bad[:8])


def _measure(name, dtype, ops):
    pts = points(name)
    data = acc.prepare(name, pts, dtype, REFS, ops=ops)
    outs = acc.torchlie_outputs(name, data, dtype, ops=ops)
    return pts, data, acc.errors_for(name, pts, data, outs, ops)


# ------------------------------------------------------------------------------------------
# exp, jacobians, act against mpmath
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_exp_float64(name):
    pts, _, e = _measure(name, torch.float64, ["exp"])
    assert np.all(e["exp"] <= EXP64), _report(name, pts, e["exp"], EXP64)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_exp_float32(name):
    pts, _, e = _measure(name, torch.float32, ["exp"])
    assert np.all(e["exp"] <= EXP32), _report(name, pts, e["exp"], EXP32)


# (Sim3: the 40-digit references of its sweep take over 5 s, whichever kind computes them first)
@pytest.mark.parametrize("kind", ["jl", "jr", "jl_inv", "jr_inv"])
@pytest.mark.parametrize("name", slow_params(GROUP_NAMES, ["Sim3"]))
def test_jacobians_float64(name, kind):
    pts, _, e = _measure(name, torch.float64, [kind])
    assert np.all(e[kind] <= JAC64), _report(name, pts, e[kind], JAC64)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_jacobians_float32(name):
    kinds = ["jl", "jr", "jl_inv", "jr_inv"]
    pts, _, e = _measure(name, torch.float32, kinds)
    for kind in kinds:
        assert np.all(e[kind] <= JAC32), f"{kind}: " + _report(name, pts, e[kind], JAC32)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_act(name, dtype):
    bound = ACT64 if dtype == torch.float64 else ACT32
    pts, _, e = _measure(name, dtype, ["act"])
    assert np.all(e["act"] <= bound), _report(name, pts, e["act"], bound)


def test_jacobian_reference_is_consistent():
    """The mpmath Jacobians satisfy exp(v + d) = exp(jl d) exp(v) to first order (a check of
    the reference itself, with a 40-digit finite difference)."""
    name = "SE3"
    v = [0.3, -0.2, 0.5, 0.4, -0.7, 1.1]
    J = acc.mp_jacobians(name, v)
    with mpmath.workdps(40):
        h = mpmath.mpf(10) ** -20
        X = mpmath.expm(acc.mp_hat(name, acc.mp_vec(v)))
        for j in range(6):
            vp = acc.mp_vec(v)
            vp[j] += h
            D = mpmath.logm(mpmath.expm(acc.mp_hat(name, vp)) * mpmath.inverse(X))
            col = [c / h for c in acc.mp_vee(name, D)]
            for i in range(6):
                assert abs(col[i] - J["jl"][i, j]) < 1e-15


# ------------------------------------------------------------------------------------------
# log
# ------------------------------------------------------------------------------------------
def _rotation_angle(name, v):
    idx = acc.ROT.get(name)
    if idx is None:
        return None
    return math.sqrt(sum(float(v[i]) ** 2 for i in idx))


def _log_bound(name, p):
    th = _rotation_angle(name, p.v)
    if th is None:
        return 1e-12
    with mpmath.workdps(40):
        gap = abs(float(mpmath.pi - mpmath.mpf(th)))
    return 1e-12 + (2e-15 / gap if gap > 0 else math.inf)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_log_float64(name):
    G = group(name)
    pts = points(name)
    X = np.stack([acc.to_float(REFS.exp(name, p.v)) for p in pts])
    got = G.log(torch.tensor(X)).numpy()
    errs = np.array([acc.log_err(got[i], acc.mp_log_candidates(name, p.v)) for i, p in enumerate(pts)])
    bounds = np.array([_log_bound(name, p) for p in pts])
    assert np.all(errs <= bounds), _report(name, pts, errs, bounds)


ROTATION_GROUPS = [n for n in GROUP_NAMES if n in acc.ROT]


def _pi_elements(name):
    """Elements with rotation angle exactly pi (as exactly as float64 allows), built three
    ways: torchlie's exp of a tangent with angle float(pi), the correctly rounded mpmath
    exp, and by hand (R = 2 a a^T - I, or -I in 2-D, with signed zeros both ways)."""
    G = group(name)
    k, n = G.dof, G.matrix_size
    out = []
    for d, axis in enumerate([np.array([1.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0),
                              np.array([0.0, 0.0, 1.0])]):
        v = np.zeros(k)
        idx = acc.ROT[name]
        v[idx] = math.pi if len(idx) == 1 else math.pi * axis
        if name in acc.TRANS:
            v[acc.TRANS[name]] = np.array([0.4, -0.9, 1.3])[: len(acc.TRANS[name])]
        if name in acc.LAMBDA:
            v[acc.LAMBDA[name]] = 0.3
        out.append((f"exp-dir{d}", G.exp(torch.tensor(v))))
        out.append((f"mp-dir{d}", torch.tensor(acc.to_float(REFS.exp(name, v)))))
        X = torch.eye(n, dtype=torch.float64)
        if len(idx) == 1:
            if d == 0:  # -I with every combination of signed zeros off the diagonal
                for z01 in (0.0, -0.0):
                    for z10 in (0.0, -0.0):
                        Xh = X.clone()
                        Xh[0, 0], Xh[1, 1], Xh[0, 1], Xh[1, 0] = -1.0, -1.0, z01, z10
                        out.append((f"hand-[[-1,{z01}],[{z10},-1]]", Xh))
            continue
        else:
            a = torch.tensor(axis, dtype=torch.float64)
            Xh = X.clone()
            Xh[:3, :3] = 2 * torch.outer(a, a) - torch.eye(3, dtype=torch.float64)
            out.append((f"hand-dir{d}", Xh))
    return out


@pytest.mark.parametrize("name", ROTATION_GROUPS)
def test_log_at_pi(name):
    """log at rotation angle pi: the angle is pi (SO2-type: +pi, the principal range is
    (-pi, pi]), exp(log X) == X, and the gradient of a weighted sum of log is finite."""
    G = group(name)
    idx = acc.ROT[name]
    problems = []
    for label, X in _pi_elements(name):
        Xr = X.clone().requires_grad_(True)
        w = G.log(Xr)
        wd = w.detach()
        ang = float(wd[idx[0]]) if len(idx) == 1 else float(wd[idx].norm())
        if not abs(ang - math.pi) <= 4e-15:
            problems.append(f"{label}: angle {ang!r}")
        back = G.exp(w.detach())
        if not (back - X).abs().max() <= 1e-14:
            problems.append(f"{label}: exp(log X) - X = {(back - X).abs().max().item():.2e}")
        wt = torch.linspace(0.5, 1.5, w.numel(), dtype=w.dtype)
        (g,) = torch.autograd.grad((w * wt).sum(), Xr)
        if not torch.isfinite(g).all():
            problems.append(f"{label}: gradient {g.tolist()}")
    assert not problems, f"{name}.log at pi: " + "; ".join(problems)


# ------------------------------------------------------------------------------------------
# finiteness of values and gradients on the whole sweep
# ------------------------------------------------------------------------------------------
FINITE_OPS = api_ops(homogeneous=False)  # conftest's table: the kernel ops, interpolate, retract


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("op", FINITE_OPS)
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_values_and_gradients_finite(name, op, dtype):
    G = group(name)
    pts = points(name)
    V = torch.tensor(np.stack([p.v for p in pts])).to(dtype)
    X = torch.tensor(np.stack([acc.to_float(REFS.exp(name, p.v)) for p in pts])).to(dtype)
    P = torch.tensor(acc.act_point(name)).to(dtype).expand(len(pts), -1).contiguous()
    a = torch.tensor(np.linspace(-1, 1, G.dof)).to(dtype).expand(len(pts), -1).contiguous()

    def run(*ins):
        """op on the sweep: tangents V (a for adjoint_apply / adjoint_transpose_apply), elements X
        (compose's second: exp(V); interpolate's first: the identity), points P; and the
        positions in ins of the arguments it differentiates."""
        V, X, P, a = ins
        args, used = [], set()
        for i, kind in enumerate(API_ARGS[op]):
            if kind == "tangent":
                j = 3 if op.startswith("adjoint_") else 0
                args.append(ins[j])
                used.add(j)
            elif kind == "point":
                args.append(P)
                used.add(2)
            elif op == "compose" and i == 1:
                args.append(G.exp(V))
                used.add(0)
            elif op == "interpolate" and i == 0:
                args.append(G.identity(len(pts), dtype=dtype))
            else:
                args.append(X)
                used.add(1)
        return call(G, op, *args), tuple(sorted(used))

    ins = [t.clone().requires_grad_(True) for t in (V, X, P, a)]
    out, used = run(*ins)
    bad = ~torch.isfinite(out).reshape(len(pts), -1).all(-1)
    assert not bad.any(), f"{name}.{op}: non-finite values at " + "; ".join(
        pts[i].label() for i in torch.nonzero(bad).flatten().tolist()[:6])
    w = torch.linspace(0.5, 1.5, out.numel(), dtype=out.dtype).reshape(out.shape)
    grads = torch.autograd.grad((out * w).sum(), [ins[i] for i in used])
    for i, g in zip(used, grads):
        badg = ~torch.isfinite(g).reshape(len(pts), -1).all(-1)
        assert not badg.any(), f"{name}.{op}: non-finite gradient wrt arg {i} at " + "; ".join(
            pts[j].label() for j in torch.nonzero(badg).flatten().tolist()[:6])


@pytest.mark.parametrize("lam", [-15.0, -8.0, -5.0, 5.0, 8.0, 15.0])
def test_sim3_jacobians_closed_form_any_scale(lam):
    """Sim3 jl / jl_inv are a closed form with no band limit in lambda (the derivative form of
    csrc/groups/sim3.h): normwise relative error against mpmath stays at rounding level for
    large scales too, where a series in ad_v would need many terms or squarings."""
    rng = np.random.default_rng(int(lam * 10) + 1000)
    for theta in (1e-6, 0.5, 0.999, 1.001, 2.0, math.pi - 1e-3):
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        v = np.concatenate([rng.standard_normal(3), theta * axis, [lam]])
        ref = REFS.jac("Sim3", v)
        vt = torch.tensor(v, dtype=torch.float64)
        for kind, fn in (("jl", group("Sim3").jl), ("jl_inv", group("Sim3").jl_inv),
                         ("jr", group("Sim3").jr)):
            R = np.array(ref[kind].tolist(), dtype=float)
            got = fn(vt).numpy()
            err = np.linalg.norm(got - R) / np.linalg.norm(R)
            assert err <= 2e-15, f"{kind} at theta={theta}, lambda={lam}: {err:.2e}"


@pytest.mark.parametrize("name", ["SO3", "SE3"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_blocked_exp_wide_angle_range(name, dtype):
    """The blocked exp kernel (vectorised coefficients, groups/so3/so3_lanes.h): angles log-uniform
    over [1e-9, 1e7] mixed within each block (series lanes, closed-form lanes and, above 2^21,
    the scalar fallback), against Rodrigues in 40-digit mpmath of the exact input. The bound
    grows with theta only by the rounding of theta itself (any double implementation has it)."""
    rng = np.random.default_rng(7)
    B = 700
    theta = 10.0 ** rng.uniform(-9, 7, B)
    axis = rng.standard_normal((B, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    w = theta[:, None] * axis
    v = np.concatenate([rng.standard_normal((B, 3)), w], 1) if name == "SE3" else w
    vt = torch.tensor(v, dtype=dtype)
    X = group(name).exp(vt).double().numpy()
    vx = vt.double().numpy()  # the exact (dtype-rounded) input
    eps = 4e-15 if dtype == torch.float64 else 6e-7
    with mpmath.workdps(40):
        for b in range(B):
            wb = [mpmath.mpf(float(x)) for x in vx[b, -3:]]
            t = mpmath.sqrt(sum(x * x for x in wb))
            W = mpmath.matrix([[0, -wb[2], wb[1]], [wb[2], 0, -wb[0]], [-wb[1], wb[0], 0]])
            a, bb = mpmath.sin(t) / t, 2 * mpmath.sin(t / 2) ** 2 / t ** 2
            R = mpmath.eye(3) + a * W + bb * W * W
            ref = np.array(R.tolist(), dtype=float)
            got = X[b, :3, :3]
            if name == "SE3":
                c = (t - mpmath.sin(t)) / t ** 3
                V = mpmath.eye(3) + bb * W + c * W * W
                tr = V * mpmath.matrix([mpmath.mpf(float(x)) for x in vx[b, :3]])
                ref = np.concatenate([ref, np.array(tr.tolist(), dtype=float)], 1)
                got = X[b, :3, :4]
            bound = eps + 4 * np.finfo(np.float64 if dtype == torch.float64 else np.float32).eps * float(t)
            err = np.max(np.abs(got - ref) / np.maximum(1, np.abs(ref)))
            assert err <= bound, f"{name} theta={float(t):.6g}: {err:.2e} > {bound:.2e}"


@pytest.mark.parametrize("name", ["SO2", "SE2"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_planar_exp_block_angles(name, dtype):
    """The SO2/SE2 exp block (lane-wise sin/cos, groups/so2/so2_lanes.h planar_exp_block_impl): angles
    of both signs, log-uniform over [1e-9, 1e7] and the doubles nearest k pi/2 (k up to 1e5,
    where sin or cos nearly vanishes), mixed within each block -- series lanes, closed-form lanes
    and, above 2^20 pi/2, the scalar fallback -- against 40-digit mpmath of the exact input.
    sin and cos must be accurate relative to themselves (the reduction is exact), and V u to the
    size of its terms; float32 = the double result rounded once."""
    rng = np.random.default_rng(17)
    B = 600
    theta = 10.0 ** rng.uniform(-9, 7, B) * rng.choice([-1.0, 1.0], B)
    k = rng.integers(1, 100000, B // 4)
    theta[::4] = k * (math.pi / 2) * rng.choice([-1.0, 1.0], B // 4)
    v = np.concatenate([rng.standard_normal((B, 2)), theta[:, None]], 1) if name == "SE2" else theta[:, None]
    vt = torch.tensor(v, dtype=dtype)
    X = group(name).exp(vt).double().numpy()
    vx = vt.double().numpy()  # the exact (dtype-rounded) input
    eps = float(np.finfo(np.float64 if dtype == torch.float64 else np.float32).eps)
    worst = 0.0
    with mpmath.workdps(40):
        for b in range(B):
            t = mpmath.mpf(float(vx[b, -1]))
            s, c = mpmath.sin(t), mpmath.cos(t)
            for got, ref in ((X[b, 1, 0], s), (X[b, 0, 1], -s), (X[b, 0, 0], c), (X[b, 1, 1], c)):
                worst = max(worst, abs(got - float(ref)) / (eps * abs(float(ref))))
            if name == "SE2":
                a, bb = s / t, (1 - c) / t
                x, y = (mpmath.mpf(float(q)) for q in vx[b, :2])
                for got, p, q in ((X[b, 0, 2], a * x, -bb * y), (X[b, 1, 2], bb * x, a * y)):
                    worst = max(worst, abs(got - float(p + q)) / (eps * (abs(float(p)) + abs(float(q)))))
                assert X[b, 2].tolist() == [0.0, 0.0, 1.0]
    # measured: float64 0.91 (SO2: sin/cos in ulps of themselves), 1.79 (SE2: V u in ulps of its
    # terms); float32 0.48 (the double result rounded once)
    assert worst <= (3.0 if dtype == torch.float64 else 1.0), worst


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_so2_log_block_atan2(dtype):
    """The SO2 log block (lane-wise atan2, groups/so2/so2_lanes.h planar_log_block_impl): on matrices
    [[c, -s], [s, c]] with (s, c) of every sign and scale, both reductions and all quadrants in one
    block, the angle equals 40-digit mpmath atan2(s, c) of the exact entries to about one ulp;
    the principal range is (-pi, pi] (y = +-0 with x < 0 gives +pi), 0 at s = c = 0, NaN for a
    non-finite entry (only in its own element)."""
    rng = np.random.default_rng(23)
    B = 500
    ang = rng.uniform(-math.pi, math.pi, B)
    ang[::5] = 10.0 ** rng.uniform(-12, 0, B // 5) * rng.choice([-1.0, 1.0], B // 5)  # near 0
    ang[1::5] = (math.pi - 10.0 ** rng.uniform(-12, 0, B // 5)) * rng.choice([-1.0, 1.0], B // 5)  # near pi
    scale = 10.0 ** rng.uniform(-30, 30, B)
    sc = np.stack([np.sin(ang), np.cos(ang)], 1) * scale[:, None]
    sc[:6] = [[0.0, -1.0], [-0.0, -2.0], [0.0, 0.0], [1e-300, -1.0], [-1e-300, -1.0], [3.0, 0.0]]
    X = np.stack([np.stack([sc[:, 1], -sc[:, 0]], 1), np.stack([sc[:, 0], sc[:, 1]], 1)], 1)
    Xt = torch.tensor(X, dtype=dtype)
    th = group("SO2").log(Xt)[:, 0].double().numpy()
    Xe = Xt.double().numpy()  # the exact (dtype-rounded) entries
    eps = float(np.finfo(np.float64 if dtype == torch.float64 else np.float32).eps)
    worst = 0.0
    with mpmath.workdps(40):
        for b in range(B):
            y = mpmath.mpf(float(Xe[b, 1, 0])) - mpmath.mpf(float(Xe[b, 0, 1]))
            x = mpmath.mpf(float(Xe[b, 0, 0])) + mpmath.mpf(float(Xe[b, 1, 1]))
            ref = float(mpmath.atan2(y, x)) if (y != 0 or x != 0) else 0.0
            ref = math.pi if ref == -math.pi else ref
            worst = max(worst, abs(th[b] - ref) / (eps * max(abs(ref), 1e-300)))
    pi = float(torch.tensor(math.pi, dtype=dtype))
    assert th[:3].tolist() == [pi, pi, 0.0]
    # measured: 1.63 ulp (float64), 0.47 (float32: the double result rounded once)
    assert worst <= (2.0 if dtype == torch.float64 else 1.0), worst
    Xb = Xt.clone()
    Xb[7, 0, 1] = float("nan")
    Xb[8, 1, 1] = float("inf")
    out = group("SO2").log(Xb)[:, 0]
    assert torch.isnan(out).tolist() == [i in (7, 8) for i in range(B)]


def test_blocked_exp_isolates_non_finite_lanes():
    """A NaN or Inf tangent inside a block makes only its own element NaN."""
    v = torch.randn(200, 6, dtype=torch.float64)
    v[70, 4] = float("nan")
    v[131, 0] = float("inf")
    X = group("SE3").exp(v)
    bad = torch.isnan(X).flatten(1).all(1)
    assert bad.tolist() == [i in (70, 131) for i in range(200)]
    keep = ~bad
    assert torch.equal(X[keep], group("SE3").exp(v[keep]))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_se2_log_block_translation(dtype):
    """The SE2 log block's V^-1 t (groups/so2/so2_lanes.h: V^-1 = [[A, t/2], [-t/2, A]], A = (t/2)
    cot(t/2) from the series below t^2 = 1 and from the angle's own sums above it): angles near 0,
    near +-pi and on both sides of |t| = 1, in one block with rotation blocks scaled by 1e-200 and
    1e200 (the sums' squares out of range: the per-element rescaled path), against 40-digit mpmath
    of atan2 and cot of the exact entries; the error in ulps of the terms A t_x, t/2 t_y."""
    rng = np.random.default_rng(29)
    B = 800
    ang = rng.uniform(-math.pi, math.pi, B)
    ang[::4] = 10.0 ** rng.uniform(-10, 0, B // 4) * rng.choice([-1.0, 1.0], B // 4)
    ang[1::4] = (math.pi - 10.0 ** rng.uniform(-12, 0, B // 4)) * rng.choice([-1.0, 1.0], B // 4)
    ang[2::4] = rng.uniform(0.97, 1.03, B // 4) * rng.choice([-1.0, 1.0], B // 4)
    scale = np.ones(B)
    scale[3::16], scale[7::16] = 1e-200, 1e200
    c, s = np.cos(ang) * scale, np.sin(ang) * scale
    X = np.zeros((B, 3, 3))
    X[:, 0, 0], X[:, 0, 1], X[:, 1, 0], X[:, 1, 1] = c, -s, s, c
    X[:, :2, 2] = rng.standard_normal((B, 2))
    X[:, 2, 2] = 1
    Xt = torch.tensor(X, dtype=dtype)
    u = group("SE2").log(Xt).double().numpy()
    Xe = Xt.double().numpy()
    eps = float(np.finfo(np.float64 if dtype == torch.float64 else np.float32).eps)
    worst = 0.0
    with mpmath.workdps(40):
        for b in range(B):
            e = [mpmath.mpf(float(q)) for q in Xe[b].ravel()]
            th = mpmath.atan2(e[3] - e[1], e[0] + e[4])
            A = th / 2 * mpmath.cot(th / 2) if th != 0 else mpmath.mpf(1)
            for got, p, q in ((u[b, 0], A * e[2], th / 2 * e[5]), (u[b, 1], -th / 2 * e[2], A * e[5])):
                worst = max(worst, float(abs(got - (p + q)) / (eps * (abs(p) + abs(q)))))
    # measured: 1.47 ulp (float64), 0.49 (float32: the double result rounded once)
    assert worst <= (2.0 if dtype == torch.float64 else 1.0), worst


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", ["SO2", "SE2", "SO3", "SE3"])
def test_blocked_kernels_lane_position_independent(name, dtype):
    """The SO2/SE2/SO3/SE3 exp and SO3/SE3 log block functions stage four elements per AVX2 step and run their lane
    loops over multiples of 8 lanes (the AVX-512 width), padding the tail: an element's result
    must not depend on its position (full step, padded tail of 1..7, batch of one), and a non-finite entry (also in the bottom row of an SE3 matrix, which the
    log does not otherwise read) poisons its own element only, wherever it sits."""
    G = group(name)
    gen = torch.Generator().manual_seed(5)
    for B in (1, 2, 3, 4, 5, 6, 7, 12, 13, 67):
        v = torch.randn(B, G.dof, generator=gen, dtype=torch.float64).to(dtype)
        X = G.exp(v)
        back = G.log(X)
        for i in range(B):
            assert torch.equal(X[i], G.exp(v[i:i + 1])[0])
            assert torch.equal(back[i], G.log(X[i:i + 1])[0])
        bad_i = B - 1  # the last element: inside the padded tail whenever B % 4 != 0
        v_bad = v.clone()
        v_bad[bad_i, -1] = float("inf")
        Xb = G.exp(v_bad)
        assert bool(torch.isnan(Xb[bad_i]).all())
        assert torch.equal(Xb[:bad_i], X[:bad_i])
        X_bad = X.clone()
        X_bad[bad_i, -1, 1] = float("nan")
        lb = G.log(X_bad)
        assert bool(torch.isnan(lb[bad_i]).all())
        assert torch.equal(lb[:bad_i], back[:bad_i])


def _equal_bits(a, b):
    """Equal NaN patterns, and the other entries equal bit for bit (signed zeros included)."""
    if not torch.equal(a.isnan(), b.isnan()):
        return False
    fin = ~a.isnan()
    itype = {torch.float64: torch.int64, torch.float32: torch.int32}.get(a.dtype, torch.int16)
    return torch.equal(a[fin].view(itype), b[fin].view(itype))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_se2_log_backward_against_mpmath(dtype):
    """The SE2 log backward block (groups/se2/se2_blocks.cpp: jr_inv(v) in closed form with a =
    (t/2) cot(t/2) and alpha = (a - 1) / t from X's rotation sums) against 40-digit mpmath of the
    definitions: jr(v) = sum_k (-ad_v)^k / (k + 1)!, ad_v from the generators' brackets,
    inverted, and gX = X^-T vee_star(jr_inv^T gv) with vee_star(w) = sum_k w_k G_k / |G_k|^2.
    Angles near 0, on both sides of |t| = 1 (where the series hands over to the closed form) and
    near +-pi; the error relative to each element's largest entry."""
    rng = np.random.default_rng(31)
    B = 240
    t = rng.uniform(-math.pi, math.pi, B)
    t[::4] = 10.0 ** rng.uniform(-9, 0, B // 4) * rng.choice([-1.0, 1.0], B // 4)
    t[1::4] = rng.uniform(0.995, 1.005, B // 4) * rng.choice([-1.0, 1.0], B // 4)
    t[2::4] = (math.pi - 10.0 ** rng.uniform(-8, -1, B // 4)) * rng.choice([-1.0, 1.0], B // 4)
    v = torch.tensor(np.stack([3 * rng.standard_normal(B), 3 * rng.standard_normal(B), t], 1), dtype=dtype)
    G = group("SE2")
    X = G.exp(v)
    u = G.log(X)
    gv = torch.tensor(rng.standard_normal((B, 3)), dtype=dtype)
    got = torch.ops.torchlie.se2_log_backward(X, u, gv).double().numpy()
    gens = [mpmath.matrix(g.tolist()) for g in G.generators(dtype=torch.float64)]
    norms = [sum(g[i // 3, i % 3] ** 2 for i in range(9)) for g in gens]
    eps = float(torch.finfo(dtype).eps)
    worst = 0.0
    with mpmath.workdps(40):
        for b in range(B):
            ub, gb = [mpmath.mpf(float(q)) for q in u[b]], [mpmath.mpf(float(q)) for q in gv[b]]
            hv = ub[0] * gens[0] + ub[1] * gens[1] + ub[2] * gens[2]
            ad = mpmath.matrix(3, 3)  # column j: the coordinates of [hat v, G_j]
            for j in range(3):
                c = hv * gens[j] - gens[j] * hv
                for k in range(3):
                    ad[k, j] = sum(c[i // 3, i % 3] * gens[k][i // 3, i % 3] for i in range(9)) / norms[k]
            jr, term = mpmath.zeros(3, 3), mpmath.eye(3)
            for k in range(60):
                jr += term
                term = term * (-ad) / (k + 2)
            w = (jr ** -1).T * mpmath.matrix(gb)
            M = (w[0] / norms[0]) * gens[0] + (w[1] / norms[1]) * gens[1] + (w[2] / norms[2]) * gens[2]
            Xm = mpmath.matrix(X[b].double().tolist())
            ref = np.array(((Xm ** -1).T * M).tolist(), dtype=float)
            worst = max(worst, float(np.abs(got[b] - ref).max() / np.abs(ref).max() / eps))
    # measured: 2.6 (float64), 1.0 (float32: the rounded inputs and result)
    assert worst <= (4.0 if dtype == torch.float64 else 2.0), worst


@pytest.mark.parametrize("name", ["SE3", "Sim3"])
@pytest.mark.parametrize("op", ["act", "act_jacobian"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.float16])
def test_blocked_act_matches_per_element_loop(name, op, dtype):
    """The act / act_jacobian block functions and their backward (core/action_lanes.h: four
    elements per step through register transposes) against the per-element loop (batch/loop.h,
    which serves broadcast batches): bit for bit at every batch size around the block and lane
    boundaries, and a non-finite entry of X, p or the gradient makes only its own element NaN."""
    G = group(name)
    ops = torch.ops.torchlie
    fwd, bwd = getattr(ops, f"{G.info.key}_{op}"), getattr(ops, f"{G.info.key}_{op}_backward")
    gshape = (3,) if op == "act" else (3, G.dof)
    gen = torch.Generator().manual_seed(5)
    for B in (1, 3, 4, 5, 8, 63, 64, 65, 67, 130, 4099):
        v = torch.randn(B, G.dof, generator=gen, dtype=torch.float64)
        X = G.exp(v).to(dtype)
        p = (3 * torch.randn(B, 3, generator=gen, dtype=torch.float64)).to(dtype)
        g = torch.randn(B, *gshape, generator=gen, dtype=torch.float64).to(dtype)
        p[::7] = 0.0
        p[1::9] = -0.0
        # X[None] (batch (1, B)) against p (batch (B,)): the same pairs through the per-element loop
        out, ref = fwd(X, p), fwd(X[None], p)[0]
        assert _equal_bits(out, ref), (B, dtype)
        gX, gp = bwd(X, p, g)
        rX, rp = bwd(X[None], p, g[None])
        assert _equal_bits(gX, rX[0]) and _equal_bits(gp, rp), (B, dtype)
        for i in sorted({0, B // 2, B - 1}):
            for k, (Xb, pb, gb) in enumerate([(X.clone(), p, g), (X, p.clone(), g), (X, p, g.clone())]):
                bad = (Xb, pb, gb)[k]
                bad.view(B, -1)[i, i % bad[0].numel()] = float("nan") if i % 2 else float("inf")
                o = fwd(Xb, pb)
                oX, op_ = bwd(Xb, pb, gb)
                keep = torch.arange(B) != i
                if k < 2:
                    assert bool(o[i].isnan().all()) and _equal_bits(o[keep], out[keep])
                assert bool(oX[i].isnan().all()) and bool(op_[i].isnan().all())
                assert _equal_bits(oX[keep], gX[keep]) and _equal_bits(op_[keep], gp[keep]), (B, i, k)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_blocked_se3_backward_lane_position_independent(dtype):
    """The SE3 exp/log backward block functions (groups/se3/se3_blocks.cpp, four elements per AVX2
    step, the last 1..3 staged one by one, lane loops over multiples of 8 lanes): each element's
    gradient equals the one computed
    alone, and equals the float64 result to one rounding of dtype; a non-finite entry in any
    input (v, X including its bottom row, or the incoming gradient) poisons its own element."""
    group("SE3")  # (loads the extension, which registers torch.ops.torchlie)
    ops = torch.ops.torchlie
    gen = torch.Generator().manual_seed(9)
    eps = torch.finfo(dtype).eps
    for B in (1, 3, 4, 5, 6, 7, 12, 13, 70):
        v = torch.randn(B, 6, generator=gen, dtype=torch.float64)
        v[::3, 3:] *= 1e-4  # series lanes mixed with closed-form lanes
        X = ops.se3_exp(v)
        gX = torch.randn(B, 4, 4, generator=gen, dtype=torch.float64)
        gv = torch.randn(B, 6, generator=gen, dtype=torch.float64)
        vd, Xd, gXd, gvd = (t.to(dtype) for t in (v, X, gX, gv))
        eb = ops.se3_exp_backward(vd, Xd, gXd)
        lb = ops.se3_log_backward(Xd, vd, gvd)
        for i in range(B):
            sl = slice(i, i + 1)
            assert torch.equal(eb[i], ops.se3_exp_backward(vd[sl], Xd[sl], gXd[sl])[0])
            assert torch.equal(lb[i], ops.se3_log_backward(Xd[sl], vd[sl], gvd[sl])[0])
        if dtype != torch.float64:  # the same double arithmetic on the rounded inputs, rounded once
            ref_e = ops.se3_exp_backward(vd.double(), Xd.double(), gXd.double())
            ref_l = ops.se3_log_backward(Xd.double(), vd.double(), gvd.double())
            assert torch.allclose(eb.double(), ref_e, rtol=eps, atol=eps * ref_e.abs().max())
            assert torch.allclose(lb.double(), ref_l, rtol=eps, atol=eps * ref_l.abs().max())
        k = B - 1
        for which in range(3):
            a, b, c = vd.clone(), Xd.clone(), gXd.clone()
            if which == 0:
                a[k, 2] = float("nan")
            elif which == 1:
                b[k, 3, 0] = float("inf")
            else:
                c[k, 1, 3] = float("nan")
            out = ops.se3_exp_backward(a, b, c)
            assert bool(torch.isnan(out[k]).all()) and torch.equal(out[:k], eb[:k])
        b, g2 = Xd.clone(), gvd.clone()
        b[k, 3, 2] = float("nan")
        out = ops.se3_log_backward(b, vd, gvd)
        assert bool(torch.isnan(out[k]).all()) and torch.equal(out[:k], lb[:k])
        g2[k, 4] = float("inf")
        out = ops.se3_log_backward(Xd, vd, g2)
        assert bool(torch.isnan(out[k]).all()) and torch.equal(out[:k], lb[:k])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_blocked_so3_backward_matches_generic_formula(dtype):
    """SO3 exp/log backward block functions (groups/so3/so3_blocks.cpp) against the generic formulas
    written out in float64 torch: gw = jr(w)^T <G_i, R^T gR> and gR = R vee_star(jr_inv(w)^T gv),
    with jr/jr_inv from torchlie's own (separately tested) jacobians; position independence and
    NaN isolation as for SE3."""
    G = group("SO3")
    ops = torch.ops.torchlie
    gen = torch.Generator().manual_seed(17)
    B = 67
    w = torch.randn(B, 3, generator=gen, dtype=torch.float64) * 1.2
    w[::4] *= 1e-5
    R = G.exp(w)
    gR = torch.randn(B, 3, 3, generator=gen, dtype=torch.float64)
    gv = torch.randn(B, 3, generator=gen, dtype=torch.float64)
    gam = G.vee(R.transpose(-1, -2) @ gR) * 2  # <G_i, M> = 2 vee(skew part of M) for SO3
    ref_e = (G.jr(w).transpose(-1, -2) @ gam[..., None])[..., 0]
    ref_l = R @ G.hat((G.jr_inv(w).transpose(-1, -2) @ gv[..., None])[..., 0]) * 0.5
    wd, Rd, gRd, gvd = (t.to(dtype) for t in (w, R, gR, gv))
    eb = ops.so3_exp_backward(wd, Rd, gRd)
    lb = ops.so3_log_backward(Rd, wd, gvd)
    tol = 1e-14 if dtype == torch.float64 else 2e-6
    assert torch.allclose(eb.double(), ref_e, rtol=tol, atol=tol)
    assert torch.allclose(lb.double(), ref_l, rtol=tol, atol=tol)
    for i in (0, 1, 64, 65, 66):
        sl = slice(i, i + 1)
        assert torch.equal(ops.so3_exp_backward(wd[sl], Rd[sl], gRd[sl])[0], eb[i])
        assert torch.equal(ops.so3_log_backward(Rd[sl], wd[sl], gvd[sl])[0], lb[i])
    Rn = Rd.clone()
    Rn[66, 2, 0] = float("nan")
    out = ops.so3_exp_backward(wd, Rn, gRd)
    assert bool(torch.isnan(out[66]).all()) and torch.equal(out[:66], eb[:66])
    out = ops.so3_log_backward(Rn, wd, gvd)
    assert bool(torch.isnan(out[66]).all()) and torch.equal(out[:66], lb[:66])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", ["SO2", "SE2", "Sim2"])
def test_blocked_planar_backward_against_matrix_exp(name, dtype):
    """SO2/SE2/Sim2 exp and log backward block functions against references built on
    torch.linalg.matrix_exp: the exp backward is the vector-Jacobian product of matrix_exp(hat(v))
    (autograd), and the log backward is X^-T vee_star(jr_inv(v)^T gv) with jr(v) = [vee(X^-1
    dX/dv_k)]_k from autograd of matrix_exp, inverted by torch.linalg.inv, and vee_star(w) =
    sum_k w_k G_k / |G_k|^2. Angles span the series and closed-form lanes, 2 pi - 1e-3 and 20
    (the log backward compared within the log's range |t| <= pi); each element's result equals
    the one computed alone; a non-finite input entry poisons its own element."""
    G = group(name)
    ops = torch.ops.torchlie
    exp_bwd, log_bwd = getattr(ops, f"{name.lower()}_exp_backward"), getattr(ops, f"{name.lower()}_log_backward")
    gen = torch.Generator().manual_seed(23)
    t = torch.tensor([0.0, 1e-7, 1e-3, 0.5, 0.999, 1.001, 2.0, 3.1, -3.1, 2 * math.pi - 1e-3, 20.0, -7.5],
                     dtype=torch.float64)
    B, K, N = 67, G.dof, G.matrix_size
    v = torch.randn(B, K, generator=gen, dtype=torch.float64)
    rot = {"SO2": 0, "SE2": 2, "Sim2": 2}[name]  # the angle's coordinate (Sim2: lambda ~ N(0, 1) after it)
    v[:, rot] = t.repeat(6)[:B]
    gX = torch.randn(B, N, N, generator=gen, dtype=torch.float64)
    gv = torch.randn(B, K, generator=gen, dtype=torch.float64)
    vr = v.clone().requires_grad_(True)
    Xr = torch.linalg.matrix_exp(G.hat(vr))
    ref_e, = torch.autograd.grad(Xr, vr, gX)
    X = Xr.detach()
    dX = torch.autograd.functional.jacobian(lambda u: torch.linalg.matrix_exp(G.hat(u)).sum(0), v,
                                            vectorize=True)  # (N, N, B, K): dX_b / dv_b, summed over b
    M = torch.linalg.inv(X)[:, None] @ dX.permute(2, 3, 0, 1)  # (B, K, N, N)
    jr = G.vee(M).transpose(-1, -2)  # (B, vee entry, k)
    w = (torch.linalg.inv(jr).transpose(-1, -2) @ gv[..., None])[..., 0]
    gens = G.generators(dtype=torch.float64)
    W = torch.einsum("bk,kij->bij", w / gens.flatten(1).square().sum(1), gens)
    ref_l = torch.linalg.inv(X).transpose(-1, -2) @ W
    vd, Xd, gXd, gvd = (a.to(dtype) for a in (v, X, gX, gv))
    eb, lb = exp_bwd(vd, Xd, gXd), log_bwd(Xd, vd, gvd)
    # relative to the element's largest entry (or 1): float64 measured up to 6.6e-15 (SE2 exp
    # backward: the entries of v up to 20 scale the rounding of matrix_exp and of the inversions);
    # float32 up to 2.3e-7 (Sim2; the rounding of the float32 inputs and result, eps_32 = 1.2e-7)
    tol = 3e-14 if dtype == torch.float64 else 8 * torch.finfo(torch.float32).eps
    in_range = v[:, rot].abs() <= math.pi  # the log's range (jr_inv has its pole at 2 pi)
    for out, ref, rows in ((eb, ref_e, slice(None)), (lb, ref_l, in_range)):
        err = (out.double() - ref)[rows].abs().flatten(1).amax(1) / ref[rows].abs().flatten(1).amax(1).clamp_min(1)
        assert float(err.max()) <= tol, (float(err.max()), int(err.argmax()))
    for i in (0, 1, 7, 63, 64, 66):
        sl = slice(i, i + 1)
        assert torch.equal(exp_bwd(vd[sl], Xd[sl], gXd[sl])[0], eb[i])
        assert torch.equal(log_bwd(Xd[sl], vd[sl], gvd[sl])[0], lb[i])
    Xn, gn, vn = Xd.clone(), gXd.clone(), vd.clone()
    Xn[66, -1, 0] = float("nan")
    gn[65, 1, 1] = float("inf")
    vn[64, 0] = float("nan")
    out = exp_bwd(vn, Xn, gn)
    assert bool(torch.isnan(out[64:]).all()) and torch.equal(out[:64], eb[:64])
    out = log_bwd(Xn, vn, gvd)
    assert bool(torch.isnan(out[64]).all()) and bool(torch.isnan(out[66]).all())
    assert torch.equal(out[:64], lb[:64]) and torch.equal(out[65], lb[65])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_blocked_sim3_backward_against_matrix_exp(dtype):
    """Sim3 exp and log backward block functions (groups/sim3/sim3_blocks.cpp: jr(v) = jl(-v) and
    its inverse applied transposed as 3-vector products, sim_coeffs_d's series and closed form
    lane-wise) against references built on torch.linalg.matrix_exp, as for the planar groups: the
    exp backward is the vector-Jacobian product of matrix_exp(hat(v)), the log backward X^-T
    vee_star(jr_inv(v)^T gv) with jr(v) = [vee(X^-1 dX/dv_k)]_k from autograd of matrix_exp.
    Angles and dilations sweep the series lanes, the closed-form lanes and the lanes left to the
    per-element formula (theta^2 < 1 with |lambda| >= 1, |lambda| > 690); each element's result
    equals the one computed alone, and a non-finite input entry poisons its own element."""
    G = group("Sim3")
    ops = torch.ops.torchlie
    V, (rot, lam, trans) = _similarity_block_tangents("Sim3")
    v = torch.tensor(V)
    B = v.shape[0]
    gen = torch.Generator().manual_seed(41)
    gX = torch.randn(B, 4, 4, generator=gen, dtype=torch.float64)
    gv = torch.randn(B, 7, generator=gen, dtype=torch.float64)
    X = G.exp(v)
    # the references where matrix_exp and a 7 x 7 inverse are accurate: |lambda| <= 40, and for
    # the log theta below the pole of jr_inv at 2 pi
    theta = v[:, 3:6].norm(dim=1)
    ok = v[:, 6].abs() <= 40
    vr = v[ok].clone().requires_grad_(True)
    Xr = torch.linalg.matrix_exp(G.hat(vr))
    ref_e, = torch.autograd.grad(Xr, vr, gX[ok])
    dX = torch.autograd.functional.jacobian(lambda u: torch.linalg.matrix_exp(G.hat(u)).sum(0), v[ok],
                                            vectorize=True)  # (4, 4, b, 7)
    Xo = Xr.detach()
    M = torch.linalg.inv(Xo)[:, None] @ dX.permute(2, 3, 0, 1)  # (b, 7, 4, 4)
    jr = G.vee(M).transpose(-1, -2)
    w = (torch.linalg.inv(jr).transpose(-1, -2) @ gv[ok][..., None])[..., 0]
    gens = G.generators(dtype=torch.float64)
    W = torch.einsum("bk,kij->bij", w / gens.flatten(1).square().sum(1), gens)
    ref_l = torch.linalg.inv(Xo).transpose(-1, -2) @ W
    vd, Xd, gXd, gvd = (a.to(dtype) for a in (v, X, gX, gv))
    eb, lb = ops.sim3_exp_backward(vd, Xd, gXd), ops.sim3_log_backward(Xd, vd, gvd)
    # relative to the element's largest entry (or 1); measured float64 up to 1.1e-14 (the log
    # backward; the references' matrix_exp and inversions at e^40 carry their own rounding, and the
    # 7 x 7 generic formula measured the same), float32 up to 2.5e-7
    tol = 4e-14 if dtype == torch.float64 else 8 * torch.finfo(torch.float32).eps
    log_rows = theta[ok] < 2 * math.pi - 0.1
    for out, ref, rows in ((eb[ok], ref_e, slice(None)), (lb[ok], ref_l, log_rows)):
        err = (out.double() - ref)[rows].abs().flatten(1).amax(1) / ref[rows].abs().flatten(1).amax(1).clamp_min(1)
        assert float(err.max()) <= tol, (float(err.max()), int(err.argmax()))
    # finite wherever the element and its gradient are representable (float32: e^|lambda| < 3e38)
    rep = v[:, 6].abs() <= (700 if dtype == torch.float64 else 80)
    assert bool(torch.isfinite(eb[rep]).all()) and bool(torch.isfinite(lb[rep & (theta < 2 * math.pi - 0.1)]).all())
    for i in (0, 1, 7, 30, 63, 64, B - 1):  # (float32: the last element's e^692 overflows, NaN alone too)
        sl = slice(i, i + 1)
        torch.testing.assert_close(ops.sim3_exp_backward(vd[sl], Xd[sl], gXd[sl])[0], eb[i], rtol=0, atol=0,
                                   equal_nan=True)
        torch.testing.assert_close(ops.sim3_log_backward(Xd[sl], vd[sl], gvd[sl])[0], lb[i], rtol=0, atol=0,
                                   equal_nan=True)
    Xn, gn, vn = Xd.clone(), gXd.clone(), vd.clone()
    Xn[B - 1, 3, 0] = float("nan")
    gn[B - 2, 1, 1] = float("inf")
    vn[B - 3, 6] = float("nan")
    same = lambda a, b: torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)  # noqa: E731
    out = ops.sim3_exp_backward(vn, Xn, gn)
    assert bool(torch.isnan(out[B - 3:]).all())
    same(out[:B - 3], eb[:B - 3])
    out = ops.sim3_log_backward(Xn, vn, gvd)
    assert bool(torch.isnan(out[B - 3]).all()) and bool(torch.isnan(out[B - 1]).all())
    same(out[:B - 3], lb[:B - 3])
    same(out[B - 2], lb[B - 2])


def _similarity_block_tangents(name):
    """(tangents, rotation / dilation / translation coordinates) of the Sim2 / Sim3 block sweep:
    angles either side of the series switch 1, near pi, 2 pi - 1e-3 and 12, each with dilations
    either side of |lambda| = 1, large, at the lanes' limit (700 for Sim2, 690 for Sim3) and
    beyond it (the per-element formula)."""
    rng = np.random.default_rng(31 if name == "Sim2" else 37)
    ths = [0.0, 1e-9, 0.3, 0.999, 1.001, 2.0, math.pi - 1e-6, 2 * math.pi - 1e-3, 12.0]
    limit = 700.0 if name == "Sim2" else 690.0
    lams = [0.0, 1e-9, -0.7, 0.999, -1.001, 1.001, 6.0, -40.0, limit - 1, -(limit - 0.5), limit + 0.5, -(limit + 2)]
    rows = []
    for th in ths:
        for lam in lams:
            if name == "Sim2":
                rows.append([*rng.standard_normal(2), th, lam])
            else:
                axis = rng.standard_normal(3)
                rows.append([*rng.standard_normal(3), *(th * axis / np.linalg.norm(axis)), lam])
    idx = ([2], [3], [0, 1]) if name == "Sim2" else ([3, 4, 5], [6], [0, 1, 2])
    return np.array(rows), idx


@pytest.mark.parametrize("name", ["Sim2", "Sim3"])
def test_blocked_similarity_exp_log_against_mpmath(name):
    """The Sim2 / Sim3 exp and log block functions (groups/sim2, groups/sim3: lane-wise sin / cos,
    atan2 or SO3's rotation lanes, exp_lane / log_lane, V's coefficients by series near the
    identity and closed forms elsewhere) against the 40-digit matrix exponential of hat(v): every
    entry within 4e-15 of max(1, |ref|) (as test_exp_float64), and log(exp(v)) = v within 4e-15 of
    max(1, |v_i|) for the rotation and the dilation, 1e-14 of max(1, |t|) for the translation (V^-1
    applied to the rounded t), where the principal rotation is v's (below pi - 1e-3); position
    independence and NaN isolation in float64 and float32."""
    G = group(name)
    V, (rot, lam, trans) = _similarity_block_tangents(name)
    n = G.matrix_size
    X = G.exp(torch.tensor(V)).numpy()
    back = G.log(torch.tensor(X)).numpy()
    with mpmath.workdps(40):
        for i, v in enumerate(V):
            ref = mpmath.expm(acc.mp_hat(name, acc.mp_vec(v)))
            for r in range(n):
                for c in range(n):
                    err = abs(mpmath.mpf(float(X[i, r, c])) - ref[r, c]) / max(1, abs(ref[r, c]))
                    assert err <= 4e-15, (v.tolist(), r, c, float(err))
            if np.linalg.norm(v[rot]) < math.pi - 1e-3:
                for part, tol in ((rot + lam, 4e-15), (trans, 1e-14)):
                    err = np.abs(back[i, part] - v[part]).max()
                    assert err <= tol * max(1, np.abs(v[part]).max()), (v.tolist(), back[i].tolist())
    # bitwise equality that treats NaN as equal to NaN (torch.equal does not): the float32 sweep
    # leaves float32's range at |lambda| = 650-700, where both sides are NaN
    same = lambda a, b: torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)  # noqa: E731
    for dtype in (torch.float64, torch.float32):
        vd = torch.tensor(V).to(dtype)
        Xd = G.exp(vd)
        bd = G.log(Xd)
        for i in (0, 1, 7, 63, 64, len(V) - 1):  # (float32: e^-+689 leaves float32's range, NaN alike)
            same(G.exp(vd[i:i + 1])[0], Xd[i])
            same(G.log(Xd[i:i + 1])[0], bd[i])
        vn, Xn = vd.clone(), Xd.clone()
        vn[5, 1], Xn[6, n - 1, 0] = float("nan"), float("inf")
        out_e, out_l = G.exp(vn), G.log(Xn)
        assert bool(torch.isnan(out_e[5]).all()) and bool(torch.isnan(out_l[6]).all())
        same(out_e[:5], Xd[:5]), same(out_e[6:], Xd[6:]), same(out_l[:6], bd[:6]), same(out_l[7:], bd[7:])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_block_matrix_exp_lanes(name, dtype):
    """SL3/Aff2 exp run lane-wise (csrc/vec_expm3.cpp) with per-lane scaling and squaring inside
    a block whose lanes need different numbers of squarings (norms from 1e-9 to 1e8: 0 to 24
    squarings and, above 2^24, the scalar path): each element equals torch.linalg.matrix_exp of
    its hat (float64 reference) to the float64 accuracy of the note's definition, equals itself
    computed alone, and a non-finite tangent poisons only its element."""
    G = group(name)
    gen = torch.Generator().manual_seed(13)
    B = 71
    dirs = torch.randn(B, G.dof, generator=gen, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    scale = 10.0 ** torch.linspace(-9, 1.3, B, dtype=torch.float64)  # up to ~20: exp stays finite
    scale[[5, 40]] = torch.tensor([3e7, 1e8], dtype=torch.float64)  # > 2^24: the scalar path
    v64 = dirs * scale[:, None]
    v64[[5, 40]] = v64[[5, 40]] * 0  # (kept finite; their huge-norm variants are checked below)
    v = v64.to(dtype)
    X = G.exp(v)
    ref = torch.linalg.matrix_exp(G.hat(v.double()))
    err = ((X.double() - ref).abs().amax((-2, -1)) / ref.abs().amax((-2, -1)))
    tol = 4e-15 if dtype == torch.float64 else 1.2e-7
    assert bool((err <= tol * (1 + scale.clamp(max=20))).all()), float(err.max())
    for i in (0, 1, 68, 69, 70):
        assert torch.equal(G.exp(v[i:i + 1])[0], X[i])
    # huge norms (no finite exponential in general): the same as the scalar path computes alone
    vh = v.clone()
    vh[3] = dirs[3].to(dtype) * 1e8
    Xh = G.exp(vh)
    assert torch.equal(Xh[:3], X[:3]) and torch.equal(Xh[4:], X[4:])
    torch.testing.assert_close(Xh[3], G.exp(vh[3:4])[0], rtol=0, atol=0, equal_nan=True)
    vn = v.clone()
    vn[70, 2] = float("nan")
    Xn = G.exp(vn)
    assert bool(torch.isnan(Xn[70]).all()) and torch.equal(Xn[:70], X[:70])


def _mp_exp_vjp(name, v, g):
    """gv_k = <G_k, L(hat(v)^T, g)>: the gradient of <g, expm(hat(v))> (the adjoint of the
    Frechet derivative L(A, .) of expm is L(A^T, .)), with L(B, E) the top-right block of
    expm([[B, E], [0, B]]) at 40 digits."""
    with mpmath.workdps(40):
        A = acc.mp_hat(name, acc.mp_vec(v))
        Z = mpmath.zeros(6, 6)
        for i in range(3):
            for j in range(3):
                Z[i, j] = Z[3 + i, 3 + j] = A[j, i]
                Z[i, 3 + j] = mpmath.mpf(float(g[i, j]))
        L = mpmath.expm(Z)
        gens = [acc.mp_hat(name, [1 if k == m else 0 for k in range(len(v))]) for m in range(len(v))]
        return [float(mpmath.fsum(gens[m][i, j] * L[i, 3 + j] for i in range(3) for j in range(3)))
                for m in range(len(v))]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_block_matrix_exp_backward_lanes(name, dtype):
    """SL3/Aff2 exp backward run lane-wise (csrc/vec_expm3.cpp: the Frechet derivative of the
    scaled Taylor polynomial and of each squaring) in a block whose lanes need different numbers
    of squarings, norms from 1e-9 to ~20 and two above 2^24 (the scalar path, jr by the series of
    ad_v): float64 against mpmath to a few ulps times the conditioning (1 + ||hat v||); float32
    is the same double arithmetic on the rounded inputs, rounded once; every element equals
    itself computed alone; a non-finite v or g poisons only its element."""
    G = group(name)
    ops = torch.ops.torchlie
    bwd = getattr(ops, f"{name.lower()}_exp_backward")
    gen = torch.Generator().manual_seed(29)
    B = 70
    dirs = torch.randn(B, G.dof, generator=gen, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    scale = 10.0 ** torch.linspace(-9, 1.3, B, dtype=torch.float64)
    v = (dirs * scale[:, None]).to(dtype)
    g = torch.randn(B, 3, 3, generator=gen, dtype=torch.float64).to(dtype)
    X = G.exp(v)
    gv = bwd(v, X, g)
    eps = torch.finfo(dtype).eps
    if dtype == torch.float64:
        for i in list(range(0, B, 7)) + [B - 1]:
            ref = torch.tensor(_mp_exp_vjp(name, v[i].tolist(), g[i]), dtype=torch.float64)
            cond = 1 + float(G.hat(v[i]).abs().sum(-2).max())
            err = float((gv[i] - ref).abs().max() / ref.abs().max())
            assert err <= 3 * eps * cond, (i, err, cond)  # measured <= 1.0 eps * cond
    else:
        ref = bwd(v.double(), X.double(), g.double())
        assert torch.allclose(gv.double(), ref, rtol=eps, atol=eps * ref.abs().max())
    for i in (0, 1, 3, 64, 66, 67, 68, 69):
        sl = slice(i, i + 1)
        assert torch.equal(bwd(v[sl], X[sl], g[sl])[0], gv[i])
    vh = v.clone()
    vh[[5, 66]] = dirs[[5, 66]].to(dtype) * 3e7  # > 2^24: the scalar formula
    gh = bwd(vh, G.exp(vh), g)
    keep = [i for i in range(B) if i not in (5, 66)]
    assert torch.equal(gh[keep], gv[keep])
    for i in (5, 66):
        torch.testing.assert_close(gh[i], bwd(vh[i:i + 1], G.exp(vh[i:i + 1]), g[i:i + 1])[0], rtol=0, atol=0,
                                   equal_nan=True)
    for k, (a, b) in enumerate([(v.clone(), g.clone()), (v.clone(), g.clone())]):
        if k == 0:
            a[69, 1] = float("nan")
        else:
            b[69, 2, 0] = float("inf")
        out = bwd(a, X, b)
        assert bool(torch.isnan(out[69]).all()) and torch.equal(out[:69], gv[:69])


_BASELINE_SCRIPT = r"""
import sys, torch, torchlie, torchlie._C
ops = torch.ops.torchlie
out = {"simd_avx2": torchlie._C.simd_avx2, "simd_avx512": torchlie._C.simd_avx512}
gen = torch.Generator().manual_seed(21)
for dt in (torch.float64, torch.float32):
    v = torch.randn(67, 6, generator=gen, dtype=torch.float64)
    v[::5, 3:] *= 1e-5
    v[13, 2] = float("nan")
    g16 = torch.randn(67, 4, 4, generator=gen, dtype=torch.float64)
    g6 = torch.randn(67, 6, generator=gen, dtype=torch.float64)
    v, g16, g6 = v.to(dt), g16.to(dt), g6.to(dt)
    X = ops.se3_exp(v)
    w = v[:, 3:].contiguous()
    res = {"se3_exp": X, "se3_log": ops.se3_log(X), "so3_exp": ops.so3_exp(w),
           "sl3_exp": ops.sl3_exp(torch.cat([v, v[:, :2]], 1) * 2), "aff2_exp": ops.aff2_exp(v * 2),
           "so3_log": ops.so3_log(ops.so3_exp(w)), "so2_exp": ops.so2_exp(v[:, 5:] * 10),
           "se2_exp": ops.se2_exp(v[:, 3:] * 3), "se3_exp_backward": ops.se3_exp_backward(v, X, g16),
           "se3_log_backward": ops.se3_log_backward(X, v, g6),
           "so3_exp_backward": ops.so3_exp_backward(w, ops.so3_exp(w), g16[:, :3, :3].contiguous()),
           "so3_log_backward": ops.so3_log_backward(ops.so3_exp(w), w, g6[:, 3:].contiguous()),
           "sl3_exp_backward": ops.sl3_exp_backward(torch.cat([v, v[:, :2]], 1) * 2,
                                                    ops.sl3_exp(torch.cat([v, v[:, :2]], 1) * 2),
                                                    g16[:, :3, :3].contiguous()),
           "aff2_exp_backward": ops.aff2_exp_backward(v * 2, ops.aff2_exp(v * 2), g16[:, 1:, 1:].contiguous()),
           # the generic per-element loop (batch/loop.h run_chunk) has both bodies too
           "se3_compose": ops.se3_compose(X, X.flip(0)), "se3_inv": ops.se3_inv(X),
           "se3_compose_backward": torch.cat([t.flatten(1) for t in ops.se3_compose_backward(X, X.flip(0), g16)], 1),
           "se3_act": ops.se3_act(X, g6[:, :3].contiguous()), "se3_adjoint": ops.se3_adjoint(X),
           "se3_act_backward": torch.cat([t.flatten(1) for t in ops.se3_act_backward(
               X, g6[:, :3].contiguous(), g6[:, 3:].contiguous())], 1),
           "sim3_act": ops.sim3_act(ops.sim3_exp(torch.cat([v, v[:, :1]], 1)), g6[:, :3].contiguous()),
           "se3_act_jacobian_backward": torch.cat([t.flatten(1) for t in ops.se3_act_jacobian_backward(
               X, g6[:, 3:].contiguous(), torch.cat([g16.flatten(1), g6[:, :2]], 1).reshape(-1, 3, 6))], 1),
           "se3_act_jacobian": ops.se3_act_jacobian(X, g6[:, 3:].contiguous()),
           "sl3_act": ops.sl3_act(ops.sl3_exp(torch.cat([v, v[:, :2]], 1) * 0.3), g6[:, :2].contiguous())}
    # position independence in this build too
    for i in (0, 65, 66):
        assert torch.equal(ops.se3_exp(v[i:i + 1])[0], X[i])
        assert torch.equal(ops.se3_log(X[i:i + 1])[0], res["se3_log"][i])
    out[str(dt)] = res
torch.save(out, sys.argv[1])
"""


@SLOW
def test_baseline_avx2_and_avx512_bodies_agree(tmp_path):
    """The vectorised kernels have AVX-512, AVX2+FMA and baseline x86-64 bodies (picked at run
    time; TORCHLIE_DISABLE_AVX512=1 caps the choice at AVX2, TORCHLIE_DISABLE_AVX2=1 forces the
    baseline). All must give the same numbers to a few ulps (multiply-add contraction differs
    between the baseline and the FMA bodies) and the same NaN pattern."""
    import subprocess
    import sys

    settings = {"default": {}, "avx2": {"TORCHLIE_DISABLE_AVX512": "1"}, "baseline": {"TORCHLIE_DISABLE_AVX2": "1"}}
    results = {}
    for key, extra in settings.items():
        env = {k: v for k, v in os.environ.items() if k not in ("TORCHLIE_DISABLE_AVX2", "TORCHLIE_DISABLE_AVX512")}
        env.update(extra)
        path = tmp_path / f"out_{key}.pt"
        subprocess.run([sys.executable, "-c", _BASELINE_SCRIPT, str(path)], env=env, check=True)
        results[key] = torch.load(path)
    assert results["baseline"]["simd_avx2"] == 0 and results["baseline"]["simd_avx512"] == 0
    assert results["avx2"]["simd_avx512"] == 0
    assert results["avx2"]["simd_avx2"] == results["default"]["simd_avx2"]
    if not results["default"]["simd_avx2"]:
        pytest.skip("this CPU has no AVX2+FMA: every run used the baseline bodies")
    pairs = [("avx2", "baseline")]
    if results["default"]["simd_avx512"]:
        pairs.append(("default", "avx2"))
    for dt in (torch.float64, torch.float32):
        eps = torch.finfo(dt).eps
        for first, second in pairs:
            for name, a in results[first][str(dt)].items():
                b = results[second][str(dt)][name]
                assert torch.equal(torch.isnan(a), torch.isnan(b)), (name, first, second)
                fin = ~torch.isnan(a)
                scale = a[fin].abs().max()
                assert torch.allclose(a[fin], b[fin], rtol=8 * eps, atol=8 * eps * scale), (name, dt, first, second)


_FLOAT32_BLOCKS_SCRIPT = r"""
import sys
import torch
import torchlie
ops = torch.ops.torchlie
gen = torch.Generator().manual_seed(3)
bad = []
def bits(t):
    return t.view(torch.int32)
for key in ("so2", "se2", "sim2", "aff2", "sl3", "so3", "se3", "sim3"):
    G = getattr(torchlie, {"sim2": "Sim2", "sim3": "Sim3", "aff2": "Aff2"}.get(key, key.upper()))
    v = (0.7 * torch.randn(67, G.dof, generator=gen, dtype=torch.float64)).float().double()
    v[5, 0] = float("nan")
    X = getattr(ops, key + "_exp")(v).float().double()
    gX = torch.randn(X.shape, generator=gen, dtype=torch.float64).float().double()
    gv = torch.randn(v.shape, generator=gen, dtype=torch.float64).float().double()
    cases = {"exp": (v,), "log": (X,), "exp_backward": (v, X, gX), "log_backward": (X, v, gv)}
    if key in ("se3", "sim3"):
        p = torch.randn(67, 3, generator=gen, dtype=torch.float64).float().double()
        gp = torch.randn(67, 3, generator=gen, dtype=torch.float64).float().double()
        gJ = torch.randn(67, 3, G.dof, generator=gen, dtype=torch.float64).float().double()
        cases.update({"act": (X, p), "act_backward": (X, p, gp), "act_jacobian": (X, p),
                      "act_jacobian_backward": (X, p, gJ)})
    for op, args in cases.items():
        f = getattr(ops, key + "_" + op)
        want = f(*args)
        got = f(*(a.float() for a in args))
        for w, g in zip(want if isinstance(want, (tuple, list)) else (want,), got if isinstance(got, (tuple, list)) else (got,)):
            w = w.float()
            same = torch.equal(w.isnan(), g.isnan()) and torch.equal(bits(w[~w.isnan()]), bits(g[~g.isnan()]))
            if not same:
                bad.append(key + "_" + op)
print(" ".join(bad))
sys.exit(1 if bad else 0)
"""


@pytest.mark.parametrize("level", ["default", "baseline"])
def test_float32_blocks_are_the_rounded_float64_blocks(level):
    """The block functions compute in double for either dtype: a float32 call (a float32 instance
    or, where the block function has none and at the baseline level, the float32 block widened for
    the float64 instance) gives bit for bit the float64 result of the same values rounded to
    float32, for every group's exp, log, their backward and SE3 / Sim3's action ops, a NaN
    element and a padded tail included."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("TORCHLIE_DISABLE_AVX2", "TORCHLIE_DISABLE_AVX512")}
    if level == "baseline":
        env["TORCHLIE_DISABLE_AVX2"] = "1"
    run = subprocess.run([sys.executable, "-c", _FLOAT32_BLOCKS_SCRIPT], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


@pytest.mark.parametrize("name", ["SO3", "SE3"])
def test_blocked_log_matches_exp_and_isolates_non_finite(name):
    """The blocked log kernel (vectorised Shepperd quaternion + atan, groups/so3/so3_lanes.h): every
    Shepperd case and both atan reductions in one block (angles from 1e-9 to pi), log(exp(v)) = v,
    and a NaN / Inf element only poisons itself."""
    G = group(name)
    rng = np.random.default_rng(11)
    B = 300
    theta = np.concatenate([10.0 ** rng.uniform(-9, 0, B // 3), rng.uniform(0, math.pi - 1e-6, B - B // 3)])
    axis = rng.standard_normal((B, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    w = theta[:, None] * axis
    v = torch.tensor(np.concatenate([rng.standard_normal((B, 3)), w], 1) if name == "SE3" else w)
    X = G.exp(v)
    back = G.log(X)
    err = (back - v).abs().amax(-1) / (1e-300 + v.abs().amax(-1))
    # conditioning of log near pi: ~eps / (pi - theta)
    bound = 1e-14 + 4e-16 / torch.tensor(math.pi - theta)
    assert bool((err <= bound).all()), float((err / bound).max())
    X = X.clone()
    X[17, 0, 1] = float("nan")
    X[200, 2, 2] = float("inf")
    out = G.log(X)
    bad = torch.isnan(out).all(-1)
    assert bad.tolist() == [i in (17, 200) for i in range(B)]
    assert torch.equal(out[~bad], G.log(X[~bad]))

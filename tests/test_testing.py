"""torchlie.testing against independent computations.

* gradcheck / gradgradcheck: a correct layer of a group element fails plain
  torch.autograd.gradcheck on the matrix (all n^2 entries perturbed, off the group) and passes the
  along-the-group check; deliberately wrong backward passes (a tangent Jacobian transposed, a
  rotation transposed, a double backward that drops terms) fail it, with a message naming the
  argument and the worst entry, whose values are those of hand-derived Jacobians;
* numerical_jacobian / analytic_jacobian: hand-derived Jacobians (G_j X and X G_j of the identity
  map, act_jacobian, the inverses of the left / right Jacobians for log from autograd of
  torch.linalg.matrix_exp);
* hard_tangents / hard_elements / random: the documented cases, elements equal to the mpmath
  exponential, on the group, exp(log) round trips;
* assert_on_group / assert_close_on_group: raise on bad input naming the index (and the distance);
* the reference path (CPU tensors routed through torchlie.reference) and torch.func.vmap.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from torch.autograd.gradcheck import GradcheckError
from torch.utils._python_dispatch import TorchDispatchMode

import torchlie
import torchlie.testing as tlt
from conftest import (DIMS, GROUP_NAMES, ROT, SCALE, TRANS, act_ref, exp_ref, expm_mp, gens, group, jr_jl_ref,
                      max_rel, random_points, random_tangents)

F64 = torch.float64


def _elements(name, batch=2, scale=0.6, seed=1):
    return exp_ref(name, random_tangents(name, batch, scale=scale, seed=seed))


def _vee_star(name, w):
    """The matrix M with <M, G_i> = w_i (the adjoint of vee)."""
    G = gens(name)
    return torch.einsum("...k,kab->...ab", w / (G * G).sum((-1, -2)), G)


def _tangent_grad_to_matrix(name, X, w, side="left"):
    """The gradient gX of the matrix X whose gradient along the group, <gX, G_i X> (left) or
    <gX, X G_i> (right), is w."""
    Xi = torch.linalg.inv(X)
    M = _vee_star(name, w)
    return M @ Xi.mT if side == "left" else Xi.mT @ M


# ------------------------------------------------------------------------------------------
# (a) a correct layer: plain gradcheck on the matrix fails, torchlie.testing.gradcheck passes
# ------------------------------------------------------------------------------------------
# groups whose log reads the structure of the element (R^T = R^-1, the structural last row): off
# the group its backward is not the derivative of the formula, so perturbing all entries fails
OFF_GROUP_FAILS = ["SE2", "Sim2", "Aff2", "SO3", "SE3", "Sim3"]


@pytest.mark.parametrize("name", OFF_GROUP_FAILS)
def test_correct_layer_fails_plain_gradcheck_and_passes_along_the_group(name):
    G = group(name)
    X = _elements(name, seed=1)
    Y0 = _elements(name, seed=2)

    def layer(X):
        return G.log(G.compose(X, Y0)).square().sum()

    assert torch.autograd.gradcheck(layer, (X.clone().requires_grad_(),), raise_exception=False) is False
    with pytest.raises(GradcheckError):
        torch.autograd.gradcheck(layer, (X.clone().requires_grad_(),))
    assert tlt.gradcheck(layer, (X,), groups={0: G}) is True
    assert tlt.gradcheck(layer, (X,), groups={0: G}, side="right") is True
    assert tlt.gradgradcheck(layer, (X,), groups={0: G}) is True


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_point_layer_passes_along_the_group(name):
    G = group(name)
    X = _elements(name, seed=3)
    p = random_points(name, 2, seed=4).requires_grad_()

    def layer(X, p):
        return G.act(G.compose(X, X), p)

    assert tlt.gradcheck(layer, (X, p), groups={0: G})
    assert tlt.gradgradcheck(layer, (X, p), groups={0: G})


# ------------------------------------------------------------------------------------------
# (b) wrong backward passes fail, naming the argument and the worst entry
# ------------------------------------------------------------------------------------------
_PATTERN = re.compile(r"worst entry d out\[([\d, ]*)\] / d (delta|input\[\d+\])\[([\d, ]*)\]: "
                      r"analytic (\S+), numerical (\S+) ")


def _worst(message):
    m = _PATTERN.search(message)
    assert m, message
    out = tuple(int(i) for i in m.group(1).split(","))
    var = tuple(int(i) for i in m.group(3).split(","))
    return out, m.group(2), var, float(m.group(4)), float(m.group(5))


def _log_function(name, transposed):
    """SE3.log etc. with a hand-written backward through the tangent: the gradient along the
    group is J^T g with J = d log(exp(delta) X) / d delta = jl(log X)^-1; ``transposed`` returns
    J g instead."""
    G = group(name)

    class Log(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            v = G.log(X)
            ctx.save_for_backward(X, v)
            return v

        @staticmethod
        def backward(ctx, g):
            X, v = ctx.saved_tensors
            J = torch.linalg.inv(torch.stack([jr_jl_ref(name, vb.detach())[1] for vb in v]))
            w = (J @ g[..., None])[..., 0] if transposed else (J.mT @ g[..., None])[..., 0]
            return _tangent_grad_to_matrix(name, X, w)

    return Log.apply


WRONG_GROUPS = [n for n in GROUP_NAMES if n != "SO2"]  # (SO2: J = 1, its transpose is itself)


@pytest.mark.parametrize("name", WRONG_GROUPS)
def test_transposed_tangent_jacobian_fails_naming_input_and_worst_entry(name):
    G = group(name)
    v0 = random_tangents(name, 2, scale=0.8, seed=5)
    X = exp_ref(name, v0)
    assert tlt.gradcheck(_log_function(name, transposed=False), (X,), groups={0: G})  # the construction is right
    wrong = _log_function(name, transposed=True)
    assert tlt.gradcheck(wrong, (X,), groups={0: G}, raise_exception=False) is False
    with pytest.raises(GradcheckError) as ei:
        tlt.gradcheck(wrong, (X,), groups={0: G})
    msg = str(ei.value)
    assert "with respect to input 0" in msg and f"{name} element" in msg, msg
    (b, i), var, (b2, j), analytic, numerical = _worst(msg)
    assert var == "delta" and b == b2
    # the true tangent Jacobian (inverse of the left Jacobian from autograd of matrix_exp)
    J = torch.linalg.inv(jr_jl_ref(name, v0[b])[1])
    assert analytic == pytest.approx(float(J[j, i]), rel=1e-5, abs=1e-9)   # the transposed entry
    assert numerical == pytest.approx(float(J[i, j]), rel=1e-5, abs=1e-7)  # the finite difference
    # and it is the worst one over the batch element's Jacobian (torch's criterion)
    ratio = (J.T - J).abs() / (1e-5 + 1e-3 * J.abs())
    assert float(ratio[i, j]) == pytest.approx(float(ratio.max()), rel=1e-3)


def _act_function(name, wrong):
    """act(X, p) for rotation groups with a hand-written backward: gp = (d act / d p)^T g and the
    gradient along the group act_jacobian^T g; wrong="X" or "p" transposes the rotation in that
    gradient."""
    G = group(name)
    r = len(TRANS.get(name, ())) or DIMS[name][2]

    class Act(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X, p):
            ctx.save_for_backward(X, p)
            return G.act(X, p)

        @staticmethod
        def backward(ctx, g):
            X, p = ctx.saved_tensors
            R = X[..., :r, :r]
            s = 1.0 / X[..., -1, -1] if name in ("Sim2", "Sim3") else torch.ones_like(X[..., 0, 0])
            Rt = R if wrong == "p" else R.mT
            gp = s[..., None] * (Rt @ g[..., None])[..., 0]
            Jac = G.act_jacobian(X, p)  # (d, k): the action's Jacobian along the group
            w = (Jac.mT @ g[..., None])[..., 0]
            if wrong == "X":
                w = (Jac.mT @ (R @ R @ g[..., None]))[..., 0]
            return _tangent_grad_to_matrix(name, X, w), gp

    return Act.apply


@pytest.mark.parametrize("name", ["SE2", "SE3", "Sim3"])
def test_wrong_argument_is_named(name):
    G = group(name)
    X = _elements(name, seed=6, scale=0.9)
    p = random_points(name, 2, seed=7).requires_grad_()
    assert tlt.gradcheck(_act_function(name, None), (X, p), groups={0: G})
    with pytest.raises(GradcheckError) as ei:
        tlt.gradcheck(_act_function(name, "p"), (X, p), groups={0: G})
    msg = str(ei.value)
    assert "with respect to input 1 is wrong" in msg, msg
    _, var, _, analytic, numerical = _worst(msg)
    assert var == "input[1]" and abs(analytic - numerical) > 1e-3
    with pytest.raises(GradcheckError) as ei:
        tlt.gradcheck(_act_function(name, "X"), (X, p), groups={0: G})
    msg = str(ei.value)
    assert "with respect to input 0 (" in msg and "perturbed along the group" in msg, msg
    assert _worst(msg)[1] == "delta"


def _log_without_second_order(name):
    """log with a correct first-order backward computed from detached tensors: its gradient has
    no dependence on X recorded, so the second derivative is wrong."""
    G = group(name)
    correct = _log_function(name, transposed=False)

    class Log(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            ctx.save_for_backward(X)
            return G.log(X)

        @staticmethod
        def backward(ctx, g):
            (X,) = ctx.saved_tensors
            Xd = X.detach().requires_grad_()
            with torch.enable_grad():
                (gX,) = torch.autograd.grad(correct(Xd), Xd, g.detach())
            return gX

    return Log.apply


@pytest.mark.parametrize("name", ["SO3", "SE3", "SL3"])
def test_gradgradcheck_catches_a_first_order_only_backward(name):
    G = group(name)
    X = _elements(name, seed=8)
    fn = _log_without_second_order(name)
    assert tlt.gradcheck(fn, (X,), groups={0: G})
    with pytest.raises(GradcheckError) as ei:
        tlt.gradgradcheck(fn, (X,), groups={0: G})
    msg = str(ei.value)
    assert msg.startswith("torchlie.testing.gradgradcheck:"), msg
    assert "first-order gradient with respect to input 0" in msg and "worst entry" in msg, msg
    assert tlt.gradgradcheck(fn, (X,), groups={0: G}, raise_exception=False) is False
    assert tlt.gradgradcheck(G.log, (X,), groups={0: G})


def _inverse_function(name, wrong):
    G = group(name)

    class Inv(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            Y = G.inv(X)
            ctx.save_for_backward(Y)
            return Y

        @staticmethod
        def backward(ctx, g):
            (Y,) = ctx.saved_tensors
            return -(Y @ g @ Y) if wrong else -(Y.mT @ g @ Y.mT)

    return Inv.apply


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("name", ["SO3", "SE3", "Sim2", "SL3"])
def test_group_valued_output_in_local_coordinates(name, side):
    G = group(name)
    X = _elements(name, seed=9, scale=0.8)
    kw = dict(groups={0: G}, output_groups={0: G}, side=side)
    assert tlt.gradcheck(_inverse_function(name, False), (X,), **kw)
    assert tlt.gradgradcheck(G.inv, (X,), **kw)
    assert tlt.gradcheck(lambda X: G.compose(X, X), (X,), **kw)
    with pytest.raises(GradcheckError) as ei:
        tlt.gradcheck(_inverse_function(name, True), (X,), **kw)
    chart = "log(Y Y0^-1)" if side == "left" else "log(Y0^-1 Y)"
    assert f"output 0 ({name} element, in local coordinates {chart})" in str(ei.value), str(ei.value)


@pytest.mark.parametrize("side", ["left", "right"])
def test_local_coordinates_of_the_identity_map_are_the_perturbation(side):
    """For fn(X) = X the output's local coordinates are delta itself (the chart log(Y Y0^-1) of
    exp(delta) X0, log(Y0^-1 Y) of X0 exp(delta)): a backward doubling the gradient is reported
    with analytic 2 and numerical 1 on the diagonal."""
    G = group("SE3")

    class Twice(torch.autograd.Function):
        @staticmethod
        def forward(ctx, X):
            return X.clone()

        @staticmethod
        def backward(ctx, g):
            return 2 * g

    X = _elements("SE3", seed=10)
    with pytest.raises(GradcheckError) as ei:
        tlt.gradcheck(Twice.apply, (X,), groups={0: G}, output_groups={0: G}, side=side)
    out, _, var, analytic, numerical = _worst(str(ei.value))
    assert out == var
    assert analytic == pytest.approx(2.0, rel=1e-9) and numerical == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_local_coordinates_are_the_logarithm_near_the_identity(name):
    """The chart of group-valued outputs is log: for Z = exp(a) near the identity it returns a
    (to the rounding of Z's entries, a few 1e-16; the series' truncation is far below it), not only
    a's first-order part (wrong by |a|^2 / 2)."""
    a = random_tangents(name, 4, scale=1.0, seed=30)
    for size in (1e-2, 1e-4):
        v = size * a / a.norm(dim=-1, keepdim=True)
        got = tlt._log_near_identity(group(name), exp_ref(name, v))
        torch.testing.assert_close(got, v, rtol=1e-12, atol=1e-15)


def test_argument_errors():
    G = torchlie.SE3
    X = _elements("SE3")
    with pytest.raises(ValueError, match=r"input 0 \(SE3 element\) is torch.float32; gradient checks need float64"):
        tlt.gradcheck(G.log, (X.float(),), groups={0: G})
    p = random_points("SE3", 2).float().requires_grad_()
    with pytest.raises(ValueError, match=r"input 1 .* is torch.float32"):
        tlt.gradcheck(G.act, (X, p), groups={0: G})
    with pytest.raises(ValueError, match=r"input 0 \(SE3 element\) is torch.float32"):
        tlt.gradgradcheck(G.log, (X.float(),), groups={0: G})
    with pytest.raises(ValueError, match="side must be 'left' or 'right'"):
        tlt.gradcheck(G.log, (X,), groups={0: G}, side="up")
    with pytest.raises(ValueError, match="argument position 1"):
        tlt.gradcheck(G.log, (X,), groups={1: G})
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3, 3\), got \(2, 4, 4\)"):
        tlt.gradcheck(torchlie.SO3.log, (X,), groups={0: torchlie.SO3})
    with pytest.raises(ValueError, match=r"output 0 must be a SE3 element"):
        tlt.gradcheck(G.log, (X,), groups={0: G}, output_groups={0: G})
    with pytest.raises(TypeError, match="torchlie group"):
        tlt.gradcheck(G.log, (X,), groups={0: "SE3"})


# ------------------------------------------------------------------------------------------
# numerical_jacobian / analytic_jacobian
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_jacobians_of_the_identity_map(name, side):
    """d (exp(delta) X) / d delta_j = G_j X, d (X exp(delta)) / d delta_j = X G_j."""
    G = group(name)
    X = _elements(name, batch=3, seed=11)
    n = DIMS[name][1]
    Gs = gens(name)
    cols = Gs[None] @ X[:, None] if side == "left" else X[:, None] @ Gs[None]  # (B, k, n, n)
    expected = cols.flatten(2).mT  # (B, n*n, k)
    A = tlt.analytic_jacobian(lambda Y: Y, X, G, side=side)
    N = tlt.numerical_jacobian(lambda Y: Y, X, G, side=side)
    assert A.shape == N.shape == (3, n * n, G.dof)
    torch.testing.assert_close(A, expected, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(N, expected, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("homogeneous", [False, True], ids=["euclidean", "homogeneous"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_jacobians_of_the_action_equal_act_jacobian(name, homogeneous):
    G = group(name)
    X = _elements(name, batch=3, seed=12)
    p = random_points(name, 3, homogeneous=homogeneous, seed=13)
    A = tlt.analytic_jacobian(lambda Y: G.act(Y, p), X, G)
    N = tlt.numerical_jacobian(lambda Y: G.act(Y, p), X, G)
    # the definition: autograd of the homogeneous action along matrix_exp of the note's generators
    ref = torch.stack([torch.autograd.functional.jacobian(
        lambda d, b=b: act_ref(name, exp_ref(name, d) @ X[b], p[b]), torch.zeros(G.dof, dtype=F64))
        for b in range(3)])
    torch.testing.assert_close(A, ref, rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(A, G.act_jacobian(X, p), rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(N, ref, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_jacobians_of_log_are_the_inverse_jacobians_of_exp(name, side):
    """d log(exp(delta) exp(v)) / d delta = jl(v)^-1, d log(exp(v) exp(delta)) / d delta = jr(v)^-1."""
    G = group(name)
    v = random_tangents(name, 2, scale=0.8, seed=14)
    X = exp_ref(name, v)
    A = tlt.analytic_jacobian(G.log, X, G, side=side)
    N = tlt.numerical_jacobian(G.log, X, G, side=side)
    ref = torch.stack([torch.linalg.inv(jr_jl_ref(name, vb)[1 if side == "left" else 0]) for vb in v])
    torch.testing.assert_close(A, ref, rtol=1e-10, atol=1e-11)
    torch.testing.assert_close(N, ref, rtol=1e-7, atol=1e-8)


def test_jacobian_shapes_and_errors():
    G = torchlie.SE3
    X = exp_ref("SE3", random_tangents("SE3", 2, 3, seed=15))
    assert tlt.analytic_jacobian(G.log, X, G).shape == (2, 3, 6, 6)
    assert tlt.numerical_jacobian(G.adjoint, X, G).shape == (2, 3, 36, 6)
    J1 = tlt.analytic_jacobian(G.log, X[1, 2], G)
    assert J1.shape == (6, 6)
    torch.testing.assert_close(J1, tlt.analytic_jacobian(G.log, X, G)[1, 2], rtol=1e-14, atol=1e-15)
    # a constant function has a zero Jacobian
    assert torch.equal(tlt.analytic_jacobian(lambda Y: torch.ones(Y.shape[:-2] + (2,), dtype=F64), X, G),
                       torch.zeros(2, 3, 2, 6, dtype=F64))
    with pytest.raises(ValueError, match="must act on each element of the batch"):
        tlt.analytic_jacobian(lambda Y: G.log(Y).sum(), X, G)
    with pytest.raises(ValueError, match="side must be"):
        tlt.numerical_jacobian(G.log, X, G, side="middle")
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        tlt.numerical_jacobian(G.log, X[..., :3, :3], G)


# ------------------------------------------------------------------------------------------
# hard_tangents / hard_elements / random
# ------------------------------------------------------------------------------------------
ALWAYS = ["identity", "tangent1e-12", "tangent1e-8", "tangent1e-5"]
ANGLES = {"angle_pi-1e-9": math.pi - 1e-9, "angle_pi-1e-4": math.pi - 1e-4, "angle2.5": 2.5}
EXPECTED_LABELS = {
    "SO2": ALWAYS + list(ANGLES),
    "SE2": ALWAYS + list(ANGLES) + ["translation1e3"],
    "Sim2": ALWAYS + list(ANGLES) + ["translation1e3", "lambda+3", "lambda-3"],
    "Aff2": ALWAYS + ["translation1e3", "near_negative_eigenvalues", "near_negative_eigenvalues_translated"],
    "SL3": ALWAYS + ["near_negative_eigenvalues", "near_negative_eigenvalues_translated"],
    "SO3": ALWAYS + list(ANGLES),
    "SE3": ALWAYS + list(ANGLES) + ["translation1e3"],
    "Sim3": ALWAYS + list(ANGLES) + ["translation1e3", "lambda+3", "lambda-3"],
}


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_hard_tangents_are_the_documented_cases(name):
    G = group(name)
    labels, V = tlt.hard_tangents(G)
    assert labels == EXPECTED_LABELS[name]
    assert V.shape == (len(labels), G.dof) and V.dtype == F64
    case = dict(zip(labels, V))
    assert torch.equal(case["identity"], torch.zeros(G.dof, dtype=F64))
    for label, norm in (("tangent1e-12", 1e-12), ("tangent1e-8", 1e-8), ("tangent1e-5", 1e-5)):
        assert float(case[label].norm()) == pytest.approx(norm, rel=1e-14)
        assert (case[label] != 0).all()  # every coordinate takes part
    for label, angle in ANGLES.items():
        if label in case:
            assert float(case[label][ROT[name]].norm()) == pytest.approx(angle, rel=0, abs=1e-15)
    if "translation1e3" in case:
        assert float(case["translation1e3"][TRANS[name]].norm()) == pytest.approx(1e3, rel=1e-15)
    for lam in (3.0, -3.0):
        if f"lambda{lam:+g}" in case:
            assert float(case[f"lambda{lam:+g}"][SCALE[name]]) == lam
    # dtype and device
    l32, V32 = tlt.hard_tangents(G, dtype=torch.float32, device="meta")
    assert l32 == labels and V32.dtype == torch.float32 and V32.device.type == "meta"


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_hard_elements_equal_the_mpmath_exponential_and_are_on_the_group(name):
    G = group(name)
    labels, V = tlt.hard_tangents(G)
    l2, H = tlt.hard_elements(G)
    assert l2 == labels and H.shape == (len(labels), G.matrix_size, G.matrix_size) and H.dtype == F64
    for i, label in enumerate(labels):
        err = max_rel(H[i], expm_mp(name, V[i]))
        assert err <= 1e-12, f"{name} {label}: rel err {err:.3g} vs mpmath expm"
    tlt.assert_on_group(H, G)
    assert G.is_valid(H).all()
    _, H32 = tlt.hard_elements(G, dtype=torch.float32)
    assert H32.dtype == torch.float32 and torch.equal(H32, H.float())
    tlt.assert_on_group(H32, G)


def _angle_gap(name, v):
    """pi - the rotation angle (the planar rotation coefficient of SL3 / Aff2), or inf."""
    idx = ROT.get(name, [2] if name in ("SL3", "Aff2") else None)
    return math.pi - float(v[idx].norm()) if idx else math.inf


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_hard_elements_log_round_trips(name):
    """exp(log X) == X for every hard element; log(exp(v)) == v to the conditioning of log near
    angle pi (eps / (pi - theta)) and to the absolute precision of the entries."""
    G = group(name)
    labels, V = tlt.hard_tangents(G)
    _, H = tlt.hard_elements(G)
    L = G.log(H)
    assert torch.isfinite(L).all(), labels
    back = exp_ref(name, L)
    for i, label in enumerate(labels):
        err = max_rel(back[i], H[i])
        assert err <= 1e-12, f"{name} {label}: exp(log X) rel err {err:.3g}"
        norm = 1.0 + float(V[i].norm())
        bound = 1e-12 * norm + 4e-16 * norm / _angle_gap(name, V[i])
        e = float((L[i] - V[i]).abs().max())
        assert e <= bound, f"{name} {label}: log(exp(v)) abs err {e:.3g} > {bound:.3g}"


@pytest.mark.parametrize("name", ["SL3", "Aff2"])
def test_near_negative_eigenvalue_elements(name):
    """A complex eigenvalue pair of argument +-(pi - 1e-4): next to the negative real axis, yet a
    real principal logarithm exists."""
    G = group(name)
    labels, H = tlt.hard_elements(G)
    for label in ("near_negative_eigenvalues", "near_negative_eigenvalues_translated"):
        X = H[labels.index(label)]
        ev = np.linalg.eigvals(X.numpy())
        pair = ev[np.abs(ev.imag) > 1e-6]
        assert len(pair) == 2 and (pair.real < 0).all(), ev
        assert np.abs(np.abs(np.angle(pair)) - (math.pi - 1e-4)).max() < 1e-12, ev


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_random_mixes_hard_and_random_elements(name):
    G = group(name)
    _, H = tlt.hard_elements(G)
    for n in (1, 5, 40):
        X = tlt.random(G, n, generator=torch.Generator().manual_seed(3))
        assert X.shape == (n, G.matrix_size, G.matrix_size) and X.dtype == F64
        tlt.assert_on_group(X, G)
        hard = [(X[i] == H).flatten(1).all(-1).any().item() for i in range(n)]
        assert sum(hard) == min(H.shape[0], (n + 1) // 2), hard
        assert torch.equal(X, tlt.random(G, n, generator=torch.Generator().manual_seed(3)))
        others = X[[not h for h in hard]]
        if len(others):  # exp of 0.5 * randn tangents: moderate logarithms
            assert float(G.log(others).norm(dim=-1).max()) < 0.5 * 6 * math.sqrt(G.dof)
    assert not torch.equal(tlt.random(G, 40, generator=torch.Generator().manual_seed(3)),
                           tlt.random(G, 40, generator=torch.Generator().manual_seed(4)))
    X32 = tlt.random(G, 6, dtype=torch.float32)
    assert X32.dtype == torch.float32
    tlt.assert_on_group(X32, G)


# ------------------------------------------------------------------------------------------
# assert_on_group / assert_close_on_group
# ------------------------------------------------------------------------------------------
def _rot(name):
    return 3 if name in ("SO3", "SE3", "Sim3") else 2


def _corruptions(name):
    n = DIMS[name][1]
    out = {}
    if name in ROT:
        out["non-orthogonal rotation block"] = lambda X: X.index_put_((torch.tensor(0), torch.tensor(0)),
                                                                       X[0, 0] + 1e-2)
        out[r"rotation block with det != \+1"] = lambda X: torch.cat([-X[:, :1], X[:, 1:]], 1) if _rot(name) == n \
            else torch.cat([torch.cat([-X[:_rot(name), :1], X[:_rot(name), 1:]], 1), X[_rot(name):]], 0)
    if name == "SL3":
        out["det != 1"] = lambda X: 1.05 * X
    if name == "Aff2":
        out["linear block with det <= 0"] = lambda X: torch.cat([torch.cat([-X[:2, :1], X[:2, 1:]], 1), X[2:]], 0)
    if name in TRANS and name != "SL3":
        out["structural last row"] = lambda X: X.index_put_((torch.tensor(n - 1), torch.tensor(0)), torch.tensor(0.25,
                                                                                                              dtype=F64))
    out["non-finite entry"] = lambda X: X.index_put_((torch.tensor(0), torch.tensor(1)), torch.tensor(math.nan,
                                                                                                      dtype=F64))
    return out


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_assert_on_group_raises_naming_the_first_index_and_why(name):
    G = group(name)
    X = exp_ref(name, random_tangents(name, 2, 3, seed=16))
    tlt.assert_on_group(X, G)
    tlt.assert_on_group(X[1, 2], G)
    tlt.assert_on_group(G.identity(4, dtype=torch.float32), G)
    for why, corrupt in _corruptions(name).items():
        Y = X.clone()
        Y[1, 0] = corrupt(Y[1, 0].clone())
        Y[1, 2] = corrupt(Y[1, 2].clone())
        assert not G.is_valid(Y)[1, 0]
        with pytest.raises(AssertionError) as ei:
            tlt.assert_on_group(Y, G)
        msg = str(ei.value)
        assert "2 of 6 element(s) are not on " + name in msg and "batch index (1, 0)" in msg, msg
        assert re.search(why, msg), (why, msg)
        with pytest.raises(AssertionError, match=r"batch index \(\)"):
            tlt.assert_on_group(Y[1, 0], G)
    with pytest.raises(AssertionError, match=r"expected shape \(\.\.\., {0}, {0}\)".format(G.matrix_size)):
        tlt.assert_on_group(X[..., :-1], G)


def test_assert_on_group_tolerance_is_dtype_aware():
    G = torchlie.SO3
    X = exp_ref("SO3", random_tangents("SO3", 4, seed=17))
    noisy = X + 1e-6 * torch.randn(X.shape, dtype=F64, generator=torch.Generator().manual_seed(0))
    with pytest.raises(AssertionError, match=r"atol 1e-08"):
        tlt.assert_on_group(noisy, G)  # float64: 1e-8
    tlt.assert_on_group(noisy.float(), G)  # float32: 1e-4
    tlt.assert_on_group(noisy, G, atol=1e-5)
    with pytest.raises(AssertionError):
        tlt.assert_on_group(noisy.float(), G, atol=1e-7)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_assert_close_on_group_distance_and_index(name):
    G = group(name)
    X = exp_ref(name, random_tangents(name, 4, seed=18))
    a = random_tangents(name, 4, seed=19)
    a = a / a.norm(dim=-1, keepdim=True)
    tlt.assert_close_on_group(X, X @ exp_ref(name, 1e-9 * a), G)
    Y = X @ exp_ref(name, 1e-9 * a)
    Y[2] = X[2] @ exp_ref(name, 0.01 * a[2])
    Y[3] = X[3] @ exp_ref(name, 0.02 * a[3])
    with pytest.raises(AssertionError) as ei:
        tlt.assert_close_on_group(X, Y, G)
    msg = str(ei.value)
    assert "2 of 4 element(s) differ" in msg and "the first at batch index (2,)" in msg, msg
    m = re.search(r"distance \|\|log\(X\^-1 Y\)\|\| = (\S+) ", msg)
    assert float(m.group(1)) == pytest.approx(0.01, rel=1e-3), msg  # log(exp(a)) = a
    assert re.search(r"the largest distance 0.02 at batch index \(3,\)", msg), msg
    tlt.assert_close_on_group(X, Y, G, atol=0.03)
    # broadcasting, float32 tolerances, non-finite entries
    tlt.assert_close_on_group(X[:1], X[:1].expand(3, -1, -1), G)
    tlt.assert_close_on_group(X.float(), X, G)
    Z = X.clone()
    Z[1, 0, 0] = math.nan
    with pytest.raises(AssertionError, match=r"batch index \(1,\): distance .* = nan \(no finite logarithm"):
        tlt.assert_close_on_group(X, Z, G)
    with pytest.raises(AssertionError, match="do not broadcast"):
        tlt.assert_close_on_group(X[:2], X[:3], G)


# ------------------------------------------------------------------------------------------
# the reference path and torch.func
# ------------------------------------------------------------------------------------------
class _TorchlieOps(TorchDispatchMode):
    """Records the torch.ops.torchlie ops dispatched inside its block."""

    def __init__(self):
        super().__init__()
        self.ops = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.namespace == "torchlie":
            self.ops.add(func.name())
        return func(*args, **(kwargs or {}))


def test_dispatch_recorder_sees_the_cpp_ops():
    G = torchlie.SE3
    X = _elements("SE3")
    with _TorchlieOps() as seen:
        tlt.gradcheck(G.log, (X,), groups={0: G})
    assert {"torchlie::se3_log", "torchlie::se3_log_backward"} <= seen.ops, seen.ops


@pytest.mark.parametrize("name", ["SO3", "SE3", "SL3", "Sim2"])
def test_on_the_reference_path(name, reference_path):
    G = group(name)
    X = _elements(name, seed=20)
    p = random_points(name, 2, seed=21).requires_grad_()
    with _TorchlieOps() as seen:
        assert tlt.gradcheck(lambda X, p: G.act(X, p), (X, p), groups={0: G})
        assert tlt.gradgradcheck(G.log, (X,), groups={0: G})
        assert tlt.gradcheck(G.inv, (X,), groups={0: G}, output_groups={0: G}, side="right")
        torch.testing.assert_close(tlt.analytic_jacobian(lambda Y: G.act(Y, p.detach()), X, G),
                                   G.act_jacobian(X, p.detach()), rtol=1e-12, atol=1e-13)
        tlt.assert_close_on_group(X, X @ exp_ref(name, torch.full((G.dof,), 1e-10, dtype=F64)), G)
        tlt.assert_on_group(tlt.random(G, 8), G)
    assert not seen.ops, f"the reference path dispatched C++ ops: {sorted(seen.ops)}"
    if name != "SO2":
        with pytest.raises(GradcheckError, match="with respect to input 0"):
            tlt.gradcheck(_log_function(name, transposed=True), (X,), groups={0: G})


@pytest.mark.filterwarnings("ignore:There is a performance drop")
@pytest.mark.parametrize("name", ["SE3", "SL3"])
def test_functions_using_vmap(name):
    """A function that maps the ops over the batch with torch.func.vmap (PyTorch's fallback loop
    for ops without a batching rule) is checked along the group like any other."""
    G = group(name)
    X = _elements(name, seed=22)
    p = random_points(name, 2, seed=23).requires_grad_()

    def layer(X, p):
        return torch.func.vmap(lambda x, q: G.act(G.compose(x, x), q))(X, p)

    torch.testing.assert_close(layer(X, p), G.act(G.compose(X, X), p), rtol=0, atol=0)
    assert tlt.gradcheck(layer, (X, p), groups={0: G})
    assert tlt.gradgradcheck(layer, (X, p), groups={0: G})
    tlt.assert_on_group(torch.func.vmap(G.exp)(random_tangents(name, 5, seed=24)), G)

"""project_normal_equations: the fused C++ Gauss-Newton accumulation of the pinhole reprojection
error against its definition (J from autograd of pi(K act(exp(delta) X, p)) through
torch.linalg.matrix_exp), the points behind the camera, non-finite inputs, broadcasting, its
fused C++ backward against autograd of the composed path, gradcheck / gradgradcheck, and PnP
refinement against OpenCV."""
from __future__ import annotations


import numpy as np
import pytest
import torch

import torchlie
from conftest import GROUP_NAMES, exp_ref, group, normal_equations_output_gradients, random_tangents

F64 = torch.float64


def _intrinsics(d, B, dtype=F64):
    if d == 3:
        K = torch.tensor([[520.0, 0.3, 320.0], [0.0, 480.0, 240.0], [0.0, 0.0, 1.0]], dtype=F64)
    else:  # a 1-D camera of the planar groups: u = (f h_0 + c h_1) / h_1
        K = torch.tensor([[400.0, 160.0], [0.0, 1.0]], dtype=F64)
    return K.expand(B, d, d).to(dtype)


def _problem(name, B=4, P=9, dtype=F64, behind=0):
    """Poses near the identity, points in front of the camera (last coordinate in [2, 5] before
    the pose), noisy observations; the first `behind` points of each problem are moved behind."""
    G = group(name)
    d = G.info.point_dim
    gen = torch.Generator().manual_seed(3)
    X = exp_ref(name, random_tangents(name, B, scale=0.1, seed=7))
    p = torch.rand(B, P, d, generator=gen, dtype=F64) * 2 - 1
    p[..., -1] = 2 + 3 * torch.rand(B, P, generator=gen, dtype=F64)
    if behind:
        p[:, :behind, -1] = -p[:, :behind, -1]
    K = _intrinsics(d, B)
    h = (K[:, None] @ G.act(X[:, None], p).unsqueeze(-1)).squeeze(-1)
    uv = h[..., :-1] / h[..., -1:] + torch.randn(B, P, d - 1, generator=gen, dtype=F64)
    w = 0.5 + torch.rand(B, P, generator=gen, dtype=F64)
    return tuple(a.to(dtype) for a in (X, p, uv, K, w))


def _definition(G, X, p, uv, K, w):
    """Sums over the points with h_{d-1} > 0 of the definition: r(delta) = pi(K act(exp(delta) X, p))
    - uv with exp = torch.linalg.matrix_exp of the generators' combination, J its autograd
    Jacobian at 0."""
    X, p, uv, K, w = (a.double() for a in (X, p, uv, K, w))
    k, n, d = G.dof, G.info.matrix_size, G.info.point_dim
    gens = G.generators(dtype=F64)
    B, P = w.shape
    A, g, c, cnt = torch.zeros(B, k, k, dtype=F64), torch.zeros(B, k, dtype=F64), torch.zeros(B, dtype=F64), []
    for b in range(B):
        def h_of(delta):
            E = torch.linalg.matrix_exp(torch.einsum("k,kij->ij", delta, gens)) @ X[b]
            if d < n:
                q = (E @ torch.cat([p[b], torch.ones(P, 1, dtype=F64)], -1).T).T
                x = q[:, :d] / q[:, d:]
            else:
                x = (E @ p[b].T).T
            return x @ K[b].T

        zero = torch.zeros(k, dtype=F64)
        front = h_of(zero)[:, -1] > 0
        cnt.append(int(front.sum()))

        def r_of(delta):
            h = h_of(delta)
            return h[:, :-1] / h[:, -1:] - uv[b]

        r = r_of(zero)[front]
        J = torch.autograd.functional.jacobian(r_of, zero)[front]  # (P', d - 1, k)
        wf = w[b][front]
        A[b] = torch.einsum("p,pak,pal->kl", wf, J, J)
        g[b] = torch.einsum("p,pak,pa->k", wf, J, r)
        c[b] = (wf[:, None] * r * r).sum()
    return A, g, c, torch.tensor(cnt)


def _close(got, ref, tol):
    scale = ref.abs().amax().clamp_min(1e-300)
    return ((got.double() - ref).abs().amax() / scale).item() < tol


@pytest.mark.parametrize("name", GROUP_NAMES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("behind", [0, 3])
def test_fused_matches_definition(name, dtype, behind):
    G = group(name)
    X, p, uv, K, w = _problem(name, dtype=dtype, behind=behind)
    A, g, c, count = G.project_normal_equations(X, p, uv, K, w, return_count=True)
    assert A.dtype == dtype and A.shape == X.shape[:-2] + (G.dof, G.dof) and count.dtype == torch.int64
    Ar, gr, cr, nr = _definition(G, X, p, uv, K, w)
    assert torch.equal(count, nr) and int(count.min()) == 9 - behind
    # measured: float64 <= 6.5e-14, float32 <= 4.8e-8 relative to the largest entry (g sums terms
    # of both signs; float32 inputs are computed in double and the result rounded to float32)
    tol = 1e-12 if dtype == F64 else 1e-5
    for got, ref in ((A, Ar), (g, gr), (c, cr)):
        assert _close(got, ref, tol), (name, dtype)
    assert torch.equal(A, A.transpose(-1, -2))


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_fused_equals_composed_path(name):
    G = group(name)
    X, p, uv, K, w = _problem(name, behind=2)
    fused = G.project_normal_equations(X, p, uv, K, w, return_count=True)
    composed = G._project_normal_equations_composed(X, p, uv, K, w)
    for a, b in zip(fused[:3], composed[:3]):
        assert _close(a, b, 1e-12)  # measured <= 8.4e-14
    assert torch.equal(fused[3], composed[3])
    # with gradients required the public function runs the fused pass in an autograd.Function
    Xg = X.clone().requires_grad_()
    out = G.project_normal_equations(Xg, p, uv, K, w)
    assert len(out) == 3 and out[0].requires_grad and out[0].grad_fn.name() == "_FusedNormalEquationsBackward"
    for a, b in zip(out, fused[:3]):
        assert _close(a.detach(), b, 1e-12)


def _composed_gradients(G, inputs, grads):
    """autograd of the composed path (act / act_jacobian and torch ops) in float64."""
    args = [t.detach().double().requires_grad_() for t in inputs]
    out = G._project_normal_equations_composed(*args)
    return torch.autograd.grad(out[:3], args, grads)


@pytest.mark.parametrize("name", GROUP_NAMES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fused_backward_equals_composed_gradients(name, dtype):
    """The C++ backward (every operand: X's n x n entries, p, uv, K, weights) against autograd of
    the composed path, with points behind the camera (zero gradients) and an unsymmetric gH."""
    G = group(name)
    inputs = _problem(name, B=4, P=9, dtype=dtype, behind=2)
    grads = normal_equations_output_gradients(G, 4)
    args = [t.clone().requires_grad_() for t in inputs]
    out = G.project_normal_equations(*args)
    assert out[0].grad_fn.name() == "_FusedNormalEquationsBackward"
    got = torch.autograd.grad(out, args, tuple(g.to(dtype) for g in grads))
    ref = _composed_gradients(G, inputs, grads)
    # measured: float64 <= 3.5e-15, float32 <= 1.2e-7 relative to each gradient's largest entry
    # (float32 operands are computed in double, the gradients rounded to float32)
    tol = 1.5e-14 if dtype == F64 else 5e-7
    for what, a, b in zip(("X", "p", "uv", "K", "weight"), got, ref):
        assert a.dtype == dtype and a.shape == b.shape
        err = ((a.double() - b).abs().amax() / b.abs().amax()).item()
        assert err < tol, (name, what, err)
    # the points behind the camera: no gradient
    for t in got[1:3] + (got[4],):
        assert torch.equal(t[:, :2], torch.zeros_like(t[:, :2]))


@pytest.mark.parametrize("name", ["SE3", "SL3", "SO2"])
def test_fused_backward_of_a_nonfinite_problem_is_nan(name):
    """A NaN operand makes its problem's sums NaN and every gradient of that problem NaN; the
    other problems' gradients are those of the clean batch, bit for bit."""
    G = group(name)
    inputs = list(_problem(name, B=3, P=6))
    grads = normal_equations_output_gradients(G, 3)

    def gradients(inputs):
        args = [t.clone().requires_grad_() for t in inputs]
        return torch.autograd.grad(G.project_normal_equations(*args), args, grads)

    clean = gradients(inputs)
    inputs[1] = inputs[1].clone()
    inputs[1][1, 3, 0] = float("nan")
    dirty = gradients(inputs)
    for a, b in zip(dirty, clean):
        assert torch.isnan(a[1]).all()
        assert torch.equal(a[0::2], b[0::2])


def test_fused_backward_broadcast_operands():
    """One pose and one K for a batch of point sets: the gradients of the broadcast operands are
    summed back to their shapes, equal to the composed path's."""
    G = group("SE3")
    X, p, uv, K, w = _problem("SE3", B=3, P=5)
    inputs = (X[0], p, uv, K[0], w)
    grads = normal_equations_output_gradients(G, 3)
    args = [t.clone().requires_grad_() for t in inputs]
    got = torch.autograd.grad(G.project_normal_equations(*args), args, grads)
    ref = _composed_gradients(G, inputs, grads)
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        # measured <= 2.0e-15 relative
        assert ((a - b).abs().amax() / b.abs().amax()).item() < 8e-15


def test_transforms_and_forward_mode_compose_the_differentiable_path():
    """torch.func.grad, jacrev and forward-mode AD (which compose act / act_jacobian) agree with the
    fused backward."""
    G = group("SE3")
    X, p, uv, K, w = _problem("SE3", B=2, P=5, behind=1)
    pg = p.clone().requires_grad_()
    (fused,) = torch.autograd.grad(G.project_normal_equations(X, pg, uv, K, w)[2].sum(), pg)
    cost = lambda p: G.project_normal_equations(X, p, uv, K, w)[2].sum()  # noqa: E731
    # the cost's gradient is a sum of r * dr/dp with residuals r = pi - uv of about 1 px from
    # projections of about 300 px: one rounding of pi (pi = h / z on the composed path, h * (1 / z)
    # fused) moves r by ~6e-14 relative; measured 3.3e-14 relative to the largest entry
    for got in (torch.func.grad(cost)(p), torch.func.jacrev(cost)(p)):
        assert ((got - fused).abs().amax() / fused.abs().amax()).item() < 1.5e-13
    t = torch.randn(p.shape, dtype=F64, generator=torch.Generator().manual_seed(1))
    _, jvp = torch.func.jvp(cost, (p,), (t,))  # measured 1.2e-14 relative to sum |fused * t|
    assert abs(jvp.item() - (fused * t).sum().item()) < 5e-14 * (fused.abs() * t.abs()).sum().item()


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_gradients_along_the_group(name):
    """gradcheck / gradgradcheck of the differentiable path (the fused backward; with
    create_graph, the composed formulas): the pose perturbed along the group (X = exp(v) X0), and
    the points, observations, intrinsics and weights."""
    G = group(name)
    X0, p, uv, K, w = _problem(name, B=2, P=4, behind=1)
    # image units of 1/100 pixel (the rows of K and uv scaled alike): entries of order 1, so that
    # gradcheck's finite differences resolve the gradients of J^T W J
    d = G.info.point_dim
    S = torch.diag(torch.tensor([0.01] * (d - 1) + [1.0], dtype=F64))
    K, uv = S @ K, 0.01 * uv
    v = torch.zeros(2, G.dof, dtype=F64, requires_grad=True)
    args = [t.clone().requires_grad_() for t in (p, uv, K, w)]

    def f(v, p, uv, K, w):
        return G.project_normal_equations(G.compose(G.exp(v), X0), p, uv, K, w)

    assert torch.autograd.gradcheck(f, (v, *args))
    assert torch.autograd.gradgradcheck(f, (v, *args))


def test_non_finite_inputs_poison_their_problem_only():
    G = torchlie.SE3
    for which in range(5):
        for bad_value in (float("nan"), float("inf")):
            args = list(_problem("SE3"))
            t = args[which].clone()
            t[1].view(-1)[-1] = bad_value  # problem 1 only, a point behind nothing
            args[which] = t
            A, g, c = G.project_normal_equations(*args)
            Ac, gc, cc, _ = G._project_normal_equations_composed(*args)
            ref = _problem("SE3")
            A0, g0, c0 = G.project_normal_equations(*ref)
            for got in (A, g, c, Ac, gc, cc):
                assert got[1].isnan().all(), (which, bad_value)
            keep = [0, 2, 3]
            assert torch.equal(A[keep], A0[keep]) and torch.equal(g[keep], g0[keep]) and torch.equal(c[keep], c0[keep])


def test_a_non_finite_point_behind_the_camera_is_not_hidden():
    X, p, uv, K, w = _problem("SE3")
    p = p.clone()
    p[0, 0] = torch.tensor([0.0, 0.0, -1.0])
    w = w.clone()
    w[0, 0] = float("nan")  # the point is behind the camera: its weight would be 0
    A, g, c = torchlie.SE3.project_normal_equations(X, p, uv, K, w)
    assert A[0].isnan().all() and c[0].isnan() and not c[1:].isnan().any()


def test_a_depth_that_overflows_poisons_its_problem():
    """Finite operands whose depth h_z overflows to inf - inf = NaN: the problem's sums are NaN on
    both paths (the in-front test would otherwise drop the point silently)."""
    X, p, uv, K, w = _problem("SE3", B=2)
    X, p, K = X.clone(), p.clone(), K.clone()
    X[0, 0, :2], X[0, 1, :2] = 1e308, -1e308  # q_x = +inf, q_y = -inf for p with x = y = 1
    p[0, 0, :2] = 1.0
    K[0, 2] = torch.tensor([1.0, 1.0, 1.0])  # h_z = q_x + q_y + q_z = NaN
    for out in (torchlie.SE3.project_normal_equations(X, p, uv, K, w),
                torchlie.SE3._project_normal_equations_composed(X, p, uv, K, w)[:3]):
        assert all(t[0].isnan().all() for t in out) and not any(t[1].isnan().any() for t in out)


def test_broadcasting_and_default_weight():
    G = torchlie.SE3
    X, p, uv, K, w = _problem("SE3", B=3)
    ones = torch.ones_like(w)
    full = G.project_normal_equations(X, p, uv, K, ones)
    assert all(torch.equal(a, b) for a, b in zip(G.project_normal_equations(X, p, uv, K), full))
    # one intrinsics matrix (3, 3) for every problem, one pose for every problem
    assert all(torch.equal(a, b) for a, b in zip(G.project_normal_equations(X, p, uv, K[0], ones), full))
    one = G.project_normal_equations(X[0], p, uv, K, ones)
    ref = G.project_normal_equations(X[0].expand(3, 4, 4), p, uv, K, ones)
    assert all(torch.equal(a, b) for a, b in zip(one, ref))


def test_errors():
    G = torchlie.SE3
    X, p, uv, K, w = _problem("SE3")
    with pytest.raises(ValueError, match=r"points of shape \(\.\.\., P, 3\)"):
        G.project_normal_equations(X, p[..., :2], uv, K, w)
    with pytest.raises(ValueError, match=r"image points of shape \(\.\.\., P, 2\)"):
        G.project_normal_equations(X, p, p, K, w)
    with pytest.raises(ValueError, match=r"intrinsics of shape \(\.\.\., 3, 3\)"):
        G.project_normal_equations(X, p, uv, K[..., :2], w)
    with pytest.raises(ValueError, match="do not broadcast"):
        G.project_normal_equations(X, p, uv[:, :5], K, w)
    with pytest.raises(TypeError, match="same dtype"):
        G.project_normal_equations(X, p, uv.float(), K, w)
    with pytest.raises(TypeError, match="floating-point"):
        G.project_normal_equations(X, p, uv, K.long(), w)
    # the registered op checks its operands itself (one batch shape, exact trailing shapes)
    op = torch.ops.torchlie.se3_project_normal_equations
    with pytest.raises(ValueError, match="intrinsics of shape"):
        op(X, p, uv, K[0], w)
    with pytest.raises(ValueError, match="image points of shape"):
        op(X, p, uv[:, :5], K, w)
    with pytest.raises(ValueError, match="weights must have shape"):
        op(X, p, uv, K, w[:, :5])
    with pytest.raises(TypeError, match="same dtype"):
        op(X, p, uv, K.float(), w)


def _pnp_problems(B, P, seed=0):
    """examples/pnp_refinement.py's problems: random cameras looking at points 4..8 units ahead,
    pixel noise 0.5, a start perturbed by about 3 degrees and 5 cm. Returns (K, pw, uv, start)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "pnp_refinement.py"
    spec = importlib.util.spec_from_file_location("pnp_refinement_example", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    K, pw, uv, _, X0 = example.make_problems(B, P, 0.5, 3.0, 0.05, torch.Generator().manual_seed(seed))
    return K, pw, uv, X0


def test_pnp_refinement_reaches_opencvs_reprojection_error():
    """Gauss-Newton on the fused normal equations converges to the reprojection error of
    cv2.solvePnPRefineLM from the same start, problem by problem."""
    import cv2
    from scipy.spatial.transform import Rotation

    B, P = 16, 32
    K, pw, uv, X0 = _pnp_problems(B, P)
    X = X0
    for _ in range(8):
        H, g, _ = torchlie.SE3.project_normal_equations(X, pw, uv, K)
        X = torchlie.SE3.retract(X, -torch.linalg.solve(H, g))
    _, g, cost = torchlie.SE3.project_normal_equations(X, pw, uv, K)
    assert g.abs().max() < 1e-6  # a stationary point
    Kn = K.numpy()
    for b in range(B):
        rvec = Rotation.from_matrix(X0[b, :3, :3].numpy()).as_rotvec().reshape(3, 1)
        tvec = X0[b, :3, 3].numpy().reshape(3, 1).copy()
        rvec, tvec = cv2.solvePnPRefineLM(pw[b].numpy(), uv[b].numpy(), Kn, np.zeros(5), rvec, tvec)
        proj, _ = cv2.projectPoints(pw[b].numpy(), rvec, tvec, Kn, np.zeros(5))
        cv_cost = float(((proj.reshape(-1, 2) - uv[b].numpy()) ** 2).sum())
        # both reach the least-squares minimum: equal costs to 1e-9 relative
        assert abs(cost[b].item() - cv_cost) <= 1e-9 * cv_cost, (b, cost[b].item(), cv_cost)

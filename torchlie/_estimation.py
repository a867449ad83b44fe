"""Estimation from point sets, batched: Hartley normalisation, the normalised DLT homography
(``torchlie.SL3.dlt``) and the small symmetric positive definite solve of a Gauss-Newton or
Levenberg-Marquardt step. On CPU (and meta) tensors without autograd each is one fused C++ pass
over the batch (torch.ops.torchlie.<name>, csrc/estimation/estimation.cpp), and so are
solve_spd's forward and first-order backward when gradients are required; otherwise (the other
two with gradients, a backward with create_graph=True, a torch.func transform, forward-mode AD,
other devices) the same formulas run as torch ops (torchlie.reference.estimation),
differentiable like every other op."""
from __future__ import annotations

from typing import Optional

import torch
from torch.autograd import forward_ad

from . import _ops
from .reference import estimation as ref

_is_functorch_wrapped = torch._C._functorch.is_functorch_wrapped_tensor
_transforms_active = torch._C._are_functorch_transforms_active
_compiling = torch.compiler.is_compiling
_HALF = (torch.float16, torch.bfloat16)


def _needs_grad(*ts):
    return torch.is_grad_enabled() and any(t.requires_grad for t in ts)


def _fused(*ts, with_grad=False):
    """The fused C++ function serves this call: CPU / meta tensors, float32 / float64, no
    torch.func transform or forward-mode AD, and no gradient required -- or, with_grad (a
    function with a first-order backward of fused calls, solve_spd), outside torch.compile
    traces."""
    if _compiling():
        if _transforms_active() or (with_grad and _needs_grad(*ts)):
            return False  # (no batching rule or forward-mode formula; a compiled trace with
            # gradients composes the torch-op formulas)
    elif forward_ad._current_level >= 0 or any(_is_functorch_wrapped(t) for t in ts):
        return False
    for t in ts:
        if not _ops.native(t) or t.dtype not in (torch.float32, torch.float64):
            return False
    return with_grad or not _needs_grad(*ts)


def _broadcast_batch(fn, operands):
    """One dtype and device for every operand (TypeError / ValueError naming fn), and the
    broadcast batch shape of (tensor, number of trailing dims) operands."""
    first = operands[0][0]
    for t, _ in operands[1:]:
        if t.dtype != first.dtype:
            raise TypeError(f"{fn}: arguments must have the same dtype, got {first.dtype} and {t.dtype}")
        if t.device != first.device:
            raise ValueError(f"{fn}: arguments must be on the same device, got {first.device} and {t.device}")
    try:
        return _ops.broadcast_shapes(*(t.shape[: t.dim() - k] for t, k in operands))
    except RuntimeError:
        raise ValueError(f"{fn}: batch shapes do not broadcast: "
                         + ", ".join(_ops._shape(t) for t, _ in operands)) from None


def _through_float32(fn, *ts):
    """float16 / bfloat16 operands computed in float32, the results rounded back."""
    dtype = ts[0].dtype
    out = fn(*(t.float() for t in ts))
    return tuple(o.to(dtype) if o.is_floating_point() else o for o in out) if isinstance(out, tuple) else out.to(dtype)


def hartley_normalize(p: torch.Tensor):
    """Hartley's normalisation of point sets: p (..., P, d) -> (T (..., d+1, d+1), T p (..., P, d)).

    T = [[s I, -s m], [0, 1]] moves each set's centroid m to the origin and scales it by
    s = sqrt(d) / mean_i |p_i - m|, so that the mean distance from the origin is sqrt(d)
    (Hartley, "In defense of the eight-point algorithm", 1997). A set whose points coincide has
    no scale: its T and normalised points are NaN, as are those of a set holding a NaN or Inf.
    """
    _ops.validate_function("hartley_normalize", (p,))
    if p.dtype in _HALF:
        return _through_float32(hartley_normalize, p)
    if _fused(p):
        return torch.ops.torchlie.hartley_normalize.default(p)
    T, pn = ref.hartley_normalize(p)
    nonfinite = ~p.isfinite().all(-1).all(-1)
    return (torch.where(nonfinite[..., None, None], torch.full_like(T, float("nan")), T),
            torch.where(nonfinite[..., None, None], torch.full_like(pn, float("nan")), pn))


def dlt(G, src: torch.Tensor, dst: torch.Tensor, weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The normalised direct linear transform: the homography H (..., 3, 3), det H = 1, that maps
    src (..., P, 2) to dst (..., P, 2), P >= 4, in the algebraic least-squares sense.

    Both point sets are Hartley-normalised (x = T1 src, u = T2 dst, ``hartley_normalize``);
    h = vec(Hn) (row-major) is the unit vector minimising sum_i w_i |A_i h|^2 with the two DLT
    rows A_i = [[p^T, 0, -u_1 p^T], [0, p^T, -u_2 p^T]] of p = (x_i, 1) (the eigenvector of the
    smallest eigenvalue of sum_i w_i A_i^T A_i, the smallest right singular vector of the stacked
    A); H = T2^-1 Hn T1, of positive determinant, scaled to det 1, so it is an element of SL3.
    weights (..., P), non-negative (default 1), multiply each correspondence's squared residual;
    the batch dimensions broadcast. The usual start for refining the transfer error with
    ``SL3.act_normal_equations``. Exact for four or more correspondences of a homography in
    general position; degenerate configurations (three collinear of four points, coincident
    points) give one of the minimisers, or NaN where the minimiser is singular (det 0) or a
    point set has no spread; a NaN or Inf in a problem's operands makes its H NaN.
    """
    g, op = G.info, "dlt"
    for name, t in (("src", src), ("dst", dst)):
        if not isinstance(t, torch.Tensor) or not t.is_floating_point():
            raise TypeError(f"{g.name}.{op}: expected a floating-point point set {name}, got "
                            f"{t.dtype if isinstance(t, torch.Tensor) else type(t).__name__}")
        if t.dim() < 2 or t.shape[-1] != 2 or t.shape[-2] < 4:
            raise ValueError(f"{g.name}.{op}: expected a point set {name} of shape (..., P, 2) with P >= 4, "
                             f"got {_ops._shape(t)}")
    if dst.shape[-2] != src.shape[-2]:
        raise ValueError(f"{g.name}.{op}: expected dst of shape (..., {src.shape[-2]}, 2) (as many points as src), "
                         f"got {_ops._shape(dst)}")
    if weights is None:
        weights = torch.ones(src.shape[-2:-1], dtype=src.dtype, device=src.device)
    if not isinstance(weights, torch.Tensor) or not weights.is_floating_point():
        raise TypeError(f"{g.name}.{op}: expected floating-point weights")
    if weights.dim() < 1 or weights.shape[-1] != src.shape[-2]:
        raise ValueError(f"{g.name}.{op}: expected weights of shape (..., {src.shape[-2]}), got {_ops._shape(weights)}")
    batch = _broadcast_batch(f"{g.name}.{op}", ((src, 2), (dst, 2), (weights, 1)))
    P = src.shape[-2]
    src, dst, weights = src.expand(batch + (P, 2)), dst.expand(batch + (P, 2)), weights.expand(batch + (P,))
    if src.dtype in _HALF:
        return _through_float32(lambda a, b, c: dlt(G, a, b, c), src, dst, weights)
    if _fused(src, dst, weights):
        return torch.ops.torchlie.homography_dlt.default(src, dst, weights)
    return ref.homography_dlt(src, dst, weights)


def solve_spd(A: torch.Tensor, b: torch.Tensor, damping: Optional[torch.Tensor] = None):
    """x = (A + diag(damping))^-1 b for symmetric positive definite systems, A (..., k, k),
    b and damping (..., k) (default 0), k <= 16, by Cholesky factorisation of the lower triangle:
    returns (x (..., k), info (...) int32), info 0 where the matrix is positive definite, else
    the order of the first leading minor that is not (as torch.linalg.cholesky_ex), with x NaN
    there. The batch dimensions broadcast. The step of a Gauss-Newton or Levenberg-Marquardt
    solver on normal equations (``act_normal_equations``, ``project_normal_equations``):
    delta = -solve_spd(JtWJ, JtWr, lam * diag(JtWJ))[0] (Marquardt's damping), without forming
    the damped matrix."""
    if damping is None:
        damping = torch.zeros_like(b) if isinstance(b, torch.Tensor) else b
    for what, t in (("matrix", A), ("right-hand side", b), ("damping", damping)):
        if not isinstance(t, torch.Tensor) or not t.is_floating_point():
            raise TypeError(f"torchlie.solve_spd: expected a floating-point {what}, got "
                            f"{t.dtype if isinstance(t, torch.Tensor) else type(t).__name__}")
    if A.dim() < 2 or A.shape[-1] != A.shape[-2] or not 1 <= A.shape[-1] <= 16:
        raise ValueError(f"torchlie.solve_spd: expected square matrices of shape (..., k, k) with 1 <= k <= 16, "
                         f"got {_ops._shape(A)}")
    k = A.shape[-1]
    if b.dim() < 1 or b.shape[-1] != k:
        raise ValueError(f"torchlie.solve_spd: expected right-hand sides of shape (..., {k}), got {_ops._shape(b)}")
    if damping.dim() < 1 or damping.shape[-1] != k:
        raise ValueError(f"torchlie.solve_spd: expected damping of shape (..., {k}), got {_ops._shape(damping)}")
    batch = _broadcast_batch("torchlie.solve_spd", ((A, 2), (b, 1), (damping, 1)))
    A, b, damping = A.expand(batch + (k, k)), b.expand(batch + (k,)), damping.expand(batch + (k,))
    if A.dtype in _HALF:
        return _through_float32(solve_spd, A, b, damping)
    if _fused(A, b, damping, with_grad=True):
        if _needs_grad(A, b, damping):
            return _SolveSpd.apply(A, b, damping)
        return torch.ops.torchlie.solve_spd.default(A, b, damping)
    return ref.solve_spd(A, b, damping)


class _SolveSpd(torch.autograd.Function):
    """solve_spd's fused forward and its fused first-order backward (torchlie::solve_spd_backward:
    with M = A + diag(damping) and x = M^-1 b, gb = M^-1 gx, the gradient of A the symmetric part
    of -gb x^T, as torch.linalg.cholesky's, and that of the damping its diagonal; zero for a
    problem whose M is not positive definite (as on the composed path) or whose damping is not
    finite (where the composed path's 0 * inf gives NaN in part): its x is NaN whatever its
    operands). A backward that must itself be differentiable (create_graph=True) differentiates
    the composed formulas (torchlie.reference.estimation) instead."""

    @staticmethod
    def forward(ctx, A, b, damping):
        x, info = torch.ops.torchlie.solve_spd.default(A, b, damping)
        ctx.save_for_backward(A, b, damping, x)
        ctx.mark_non_differentiable(info)
        return x, info

    @staticmethod
    def backward(ctx, gx, _ginfo):
        A, b, damping, x = ctx.saved_tensors
        if not torch.is_grad_enabled():
            return torch.ops.torchlie.solve_spd_backward.default(A, damping, x, gx)
        needs = ctx.needs_input_grad
        wanted = [t for t, need in zip((A, b, damping), needs) if need]
        with torch.enable_grad():
            out = ref.solve_spd(A, b, damping)[0]
        grads = iter(torch.autograd.grad(out, wanted, gx, create_graph=True, allow_unused=True))
        return tuple(next(grads) if need else None for need in needs)

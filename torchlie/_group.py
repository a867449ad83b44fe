"""The namespace object of one group: ``torchlie.SE3.exp(v)`` and friends."""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch.autograd import forward_ad

from . import _autocast
from . import _ops
from . import _checking
from . import _formats
from . import _transforms
from ._transforms import only_vmapped as _only_vmapped
from . import reference as ref
from ._groups import GroupInfo
from ._ops import _NATIVE_DEVICES as _NATIVE, native
from ._optable import DIFFERENTIABLE, JACOBIAN_KINDS, OPS


def _needs_grad(*ts):
    return torch.is_grad_enabled() and any(t.requires_grad for t in ts)


class LieGroup:
    """Batched operations of one matrix Lie group of the note.

    Elements are (..., n, n) matrices, tangent vectors (..., k) coefficient vectors in the
    note's generator basis (``generators()``), points (..., d) Euclidean or (..., n)
    homogeneous. Every operation takes any leading batch shape, broadcasts the batch
    dimensions of binary operations, and is differentiable (docs/conventions.md).
    """

    def __init__(self, info: GroupInfo):
        self.info = info
        self.name = info.name
        self.dof = info.dof
        self.matrix_size = info.matrix_size
        self.point_dim = info.point_dim
        self._ops = _ops.OpTable(info)
        self._fn = _ops.build_functions(info)
        self._transform_fn = _transforms.build_transform_functions(info, self._ops)
        # one router per differentiable op (and per Jacobian kind), built once
        self._route = {name: _router(self, name) for name in DIFFERENTIABLE if name != "jacobian"}
        for kind in JACOBIAN_KINDS:
            self._route[kind] = _router(self, "jacobian", kind)
        # conversions (quaternions, (R, t), vectors, ...) and between / local / plus / tangent_grad
        _formats.install(self)

    def __reduce__(self):
        # the group objects are singletons: pickling (torch.save, spawn / forkserver DataLoader
        # workers, copy.deepcopy) refers to the module-level torchlie.<name>
        return (_group_by_name, (self.name,))

    def __repr__(self):
        return f"torchlie.{self.name}(dof={self.dof}, matrix_size={self.matrix_size}, point_dim={self.point_dim})"

    # ------------------------------------------------------------------ algebra
    def generators(self, dtype=None, device=None) -> torch.Tensor:
        """The note's generators G_1..G_k, shape (k, n, n)."""
        return torch.tensor(self.info.generators, dtype=dtype or torch.get_default_dtype(), device=device)

    @_autocast.policy
    def hat(self, v: torch.Tensor) -> torch.Tensor:
        """alg(v) = sum_i v_i G_i (eq 2): (..., k) -> (..., n, n)."""
        _ops.check_tangent(self.info, "hat", v)
        return ref.hat(self.info, v)

    @_autocast.policy
    def vee(self, M: torch.Tensor) -> torch.Tensor:
        """Coefficients of the least-squares (Frobenius) projection of M onto the algebra."""
        _ops.check_matrix(self.info, "vee", M, "matrix")
        return ref.vee(self.info, M)

    # ------------------------------------------------------------------ exp / log
    # On CPU (and meta / fake tensors) every op is the registered C++ op, with or without
    # autograd: its Autograd kernel is C++ (csrc/library/autograd.cpp). Other devices run the
    # pure-PyTorch reference, through an autograd.Function when gradients are needed (_router).
    def exp(self, v: torch.Tensor) -> torch.Tensor:
        """Matrix exponential of hat(v): (..., k) -> (..., n, n)."""
        return self._route["exp"](v)

    def log(self, X: torch.Tensor) -> torch.Tensor:
        """Principal logarithm: (..., n, n) -> (..., k); NaN where none exists (SL3, Aff2)."""
        return self._route["log"](X)

    # ------------------------------------------------------------------ group structure
    def inv(self, X: torch.Tensor) -> torch.Tensor:
        """Structure-aware inverse (eq 37, 48, 57, 72, 93, 114, 132; SL3 by the adjugate)."""
        return self._route["inv"](X)

    def compose(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        """X @ Y with broadcasting of the leading dimensions."""
        return self._route["compose"](X, Y)

    def act(self, X: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Group action on points: (..., d) Euclidean (dehomogenised) or (..., n) homogeneous."""
        return self._route["act"](X, p)

    @_autocast.policy
    def act_jacobian(self, X: torch.Tensor, p: torch.Tensor, side: str = "left") -> torch.Tensor:
        """d act(exp(delta) X, p) / d delta at delta = 0 (side="left", eq 35), or
        d act(X exp(delta), p) / d delta (side="right": the left one times Adj_X):
        (..., d, k) or (..., n, k)."""
        if side == "left":
            return self._route["act_jacobian"](X, p)
        if side == "right":
            # the point batch and X's batch broadcast as in act_jacobian: J (..., d, k) @ Adj_X
            return self._route["act_jacobian"](X, p) @ self.adjoint(X)
        raise ValueError(f'{self.name}.act_jacobian: side must be "left" or "right", got {side!r}')

    def adjoint(self, X: torch.Tensor) -> torch.Tensor:
        """Adj_X (..., k, k), with Adj_X a = vee(X hat(a) X^-1) (eq 17)."""
        return self._route["adjoint"](X)

    def adjoint_apply(self, X: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Adj_X a without forming the batch of k x k matrices."""
        return self._route["adjoint_apply"](X, a)

    def adjoint_transpose_apply(self, X: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """Adj_X^T g (moves a gradient/wrench between frames)."""
        return self._route["adjoint_transpose_apply"](X, g)

    @_autocast.policy
    def act_normal_equations(self, X: torch.Tensor, p: torch.Tensor, target: torch.Tensor,
                             weight: Optional[torch.Tensor] = None):
        """Gauss-Newton normal equations of the point action, summed over each problem's points.

        X (..., n, n), p and target (..., P, d) Euclidean points, weight (..., P) (default 1).
        With r_i = act(X, p_i) - target_i and J_i = act_jacobian(X, p_i):
        returns (sum w_i J_i^T J_i (..., k, k), sum w_i J_i^T r_i (..., k), sum w_i |r_i|^2 (...)).
        The step delta = -solve(JtWJ, JtWr) is applied as retract(X, delta).

        On CPU this is one fused C++ pass (no (..., P, d, k) Jacobian buffer), and so is its
        first-order backward (the C++ op torchlie::<key>_act_normal_equations_backward); under
        vmap without gradients the fused pass runs through its batching kernel. A backward that
        must itself be differentiable (create_graph=True), torch.func.grad / jacrev / jvp,
        forward-mode AD, homogeneous points, torch.compile traces that require gradients and
        other devices compose act / act_jacobian instead, so it is differentiable like every
        other op.
        """
        if weight is None:
            weight = torch.ones(p.shape[:-1], dtype=p.dtype, device=p.device)
        batch, points = self._normal_equations_shapes(X, p, target, weight)
        if _checking.enabled and _checking.is_enabled():
            _checking.check_elements(self.info, "act_normal_equations", X)
        euclidean = p.shape[-1] == self.info.point_dim
        grad = _needs_grad(X, p, target, weight)
        if (euclidean and native(X) and X.dtype in (torch.float32, torch.float64)
                and _fused_serves(grad, X, p, target, weight)):
            # the fused kernel takes one batch shape: broadcast operands are expanded to it (and
            # their gradients summed back by autograd)
            n, d = self.info.matrix_size, self.info.point_dim
            args = (X.expand(batch + (n, n)), p.expand(batch + points + (d,)), target.expand(batch + points + (d,)),
                    weight.expand(batch + points))
            if grad:
                return _FusedNormalEquations.apply(self, "act_normal_equations", *args)
            return self._ops.act_normal_equations(*args)
        return self._act_normal_equations_composed(X, p, target, weight)

    def _act_normal_equations_composed(self, X, p, target, weight):
        """act_normal_equations from differentiable ops (autograd, transforms, other devices)."""
        Xb = X.unsqueeze(-3)
        r = self.act(Xb, p) - target
        J = self.act_jacobian(Xb, p)
        wJ = weight[..., None, None] * J
        return (torch.einsum("...pak,...pal->...kl", wJ, J), torch.einsum("...pak,...pa->...k", wJ, r),
                (weight[..., None] * r * r).sum((-1, -2)))

    def _normal_equations_shapes(self, X, p, target, weight):
        """act_normal_equations' operand checks (the same for its fused and composed paths):
        X (..., n, n); p and target (..., P, d) or (..., P, n) of one point size; weight (..., P);
        one dtype and device; batch shapes that broadcast. Returns the broadcast batch shape and
        (P,)."""
        g, op = self.info, "act_normal_equations"
        _ops.check_matrix(g, op, X)
        _ops.check_dtype(g, op, p, "point")
        _ops.check_dtype(g, op, target, "target")
        d, n = g.point_dim, g.matrix_size
        if p.dim() < 2 or p.shape[-1] not in (d, n):
            sizes = f"(..., P, {d})" if d == n else f"(..., P, {d}) (Euclidean) or (..., P, {n}) (homogeneous)"
            raise ValueError(f"{g.name}.{op}: expected points of shape {sizes}, got {_ops._shape(p)}")
        pd = p.shape[-1]
        if target.dim() < 2 or target.shape[-1] != pd:
            raise ValueError(f"{g.name}.{op}: expected targets of shape (..., P, {pd}) like the points, "
                             f"got {_ops._shape(target)}")
        _ops.check_dtype(g, op, weight, "weight")
        if weight.dim() < 1:
            raise ValueError(f"{g.name}.{op}: expected weights of shape (..., P), got {_ops._shape(weight)}")
        for t in (p, target, weight):
            _ops.check_pair(g, op, X, t)
        try:
            per_point = _ops.broadcast_shapes(p.shape[:-1], target.shape[:-1], weight.shape)
            batch = _ops.broadcast_shapes(X.shape[:-2], per_point[:-1])
        except RuntimeError:
            raise ValueError(f"{g.name}.{op}: shapes do not broadcast: X {_ops._shape(X)}, points "
                             f"{_ops._shape(p)}, targets {_ops._shape(target)}, weights {_ops._shape(weight)}") from None
        return tuple(batch), (per_point[-1],)

    @_autocast.policy
    def project_normal_equations(self, X: torch.Tensor, p: torch.Tensor, uv: torch.Tensor, K: torch.Tensor,
                                 weight: Optional[torch.Tensor] = None, return_count: bool = False):
        """Gauss-Newton normal equations of the pinhole reprojection error, summed over each
        problem's points (PnP refinement, bundle-adjustment layers).

        X (..., n, n) the camera pose (world to camera), p (..., P, d) points, uv (..., P, d - 1)
        their observed image points, K (..., d, d) the intrinsics, weight (..., P) (default 1).
        With h_i = K act(X, p_i), r_i = h_i[:-1] / h_i[-1] - uv_i and J_i = d r_i / d delta under
        X <- exp(delta) X, returns (sum w_i J_i^T J_i (..., k, k), sum w_i J_i^T r_i (..., k),
        sum w_i |r_i|^2 (...)) over the points in front of the camera (h_i[-1] > 0; the others
        get weight 0), and with ``return_count=True`` also the number of those points (...,)
        (int64). A NaN or Inf in any operand of a problem, or a depth h_i[-1] that overflows to
        one, makes its sums NaN. The step
        delta = -solve(JtWJ, JtWr) is applied as retract(X, delta).

        On CPU this is one fused C++ pass, and so is its first-order backward (the C++ op
        torchlie::<key>_project_normal_equations_backward): gradients with respect to X (its
        n x n entries), p, uv, K and weight. A backward that must itself be differentiable
        (create_graph=True), torch.func.grad / jacrev / jvp, forward-mode AD, torch.compile
        traces that require gradients and other devices compose act / act_jacobian instead, so
        it is differentiable like every other op.
        """
        if weight is None:
            weight = torch.ones(p.shape[:-1], dtype=p.dtype, device=p.device)
        batch, points = self._projection_shapes(X, p, uv, K, weight)
        if _checking.enabled and _checking.is_enabled():
            _checking.check_elements(self.info, "project_normal_equations", X)
        d, n = self.info.point_dim, self.info.matrix_size
        grad = _needs_grad(X, p, uv, K, weight)
        if native(X) and X.dtype in (torch.float32, torch.float64) and _fused_serves(grad, X, p, uv, K, weight):
            # the fused kernel takes one batch shape: broadcast operands are expanded to it (and
            # their gradients summed back by autograd)
            args = (X.expand(batch + (n, n)), p.expand(batch + points + (d,)),
                    uv.expand(batch + points + (d - 1,)), K.expand(batch + (d, d)), weight.expand(batch + points))
            if grad:
                out = _FusedNormalEquations.apply(self, "project_normal_equations", *args)
            else:
                out = self._ops.project_normal_equations(*args)
        else:
            out = self._project_normal_equations_composed(X, p, uv, K, weight)
        return out if return_count else out[:3]

    def _project_normal_equations_composed(self, X, p, uv, K, weight):
        """project_normal_equations from differentiable ops (autograd, other devices)."""
        Xb, Kb = X.unsqueeze(-3), K.unsqueeze(-3)
        h = (Kb @ self.act(Xb, p).unsqueeze(-1)).squeeze(-1)
        z = h[..., -1]
        front = z > 0
        zs = torch.where(front, z, torch.ones_like(z))  # no 1/0 (nor its NaN gradient) behind the camera
        proj = h[..., :-1] / zs[..., None]
        r = proj - uv
        dproj = (Kb[..., :-1, :] - proj[..., :, None] * Kb[..., -1:, :]) / zs[..., None, None]
        J = dproj @ self.act_jacobian(Xb, p)
        w = torch.where(front, weight, torch.zeros_like(weight))
        wJ = w[..., None, None] * J
        H = torch.einsum("...pak,...pal->...kl", wJ, J)
        g = torch.einsum("...pak,...pa->...k", wJ, r)
        cost = (w[..., None] * r * r).sum((-1, -2))
        finite = (X.isfinite().all(-1).all(-1) & K.isfinite().all(-1).all(-1) & p.isfinite().all(-1).all(-1)
                  & uv.isfinite().all(-1).all(-1) & weight.isfinite().all(-1) & z.isfinite().all(-1))
        nan = torch.full((), float("nan"), dtype=H.dtype, device=H.device)
        return (torch.where(finite[..., None, None], H, nan), torch.where(finite[..., None], g, nan),
                torch.where(finite, cost, nan), front.sum(-1))

    def _projection_shapes(self, X, p, uv, K, weight):
        """project_normal_equations' operand checks (the same for its fused and composed paths):
        X (..., n, n); p (..., P, d); uv (..., P, d - 1); K (..., d, d); weight (..., P); one dtype
        and device; batch shapes that broadcast. Returns the broadcast batch shape and (P,)."""
        g, op = self.info, "project_normal_equations"
        d = g.point_dim
        _ops.check_matrix(g, op, X)
        for t, what, trailing in ((p, "points", f"(..., P, {d})"), (uv, "image points", f"(..., P, {d - 1})"),
                                  (K, "intrinsics", f"(..., {d}, {d})"), (weight, "weights", "(..., P)")):
            _ops.check_dtype(g, op, t, what)
            _ops.check_pair(g, op, X, t)
        if p.dim() < 2 or p.shape[-1] != d:
            raise ValueError(f"{g.name}.{op}: expected points of shape (..., P, {d}), got {_ops._shape(p)}")
        if uv.dim() < 2 or uv.shape[-1] != d - 1:
            raise ValueError(f"{g.name}.{op}: expected image points of shape (..., P, {d - 1}), got {_ops._shape(uv)}")
        if K.dim() < 2 or K.shape[-2:] != (d, d):
            raise ValueError(f"{g.name}.{op}: expected intrinsics of shape (..., {d}, {d}), got {_ops._shape(K)}")
        if weight.dim() < 1:
            raise ValueError(f"{g.name}.{op}: expected weights of shape (..., P), got {_ops._shape(weight)}")
        try:
            per_point = _ops.broadcast_shapes(p.shape[:-1], uv.shape[:-1], weight.shape)
            batch = _ops.broadcast_shapes(X.shape[:-2], K.shape[:-2], per_point[:-1])
        except RuntimeError:
            raise ValueError(f"{g.name}.{op}: shapes do not broadcast: X {_ops._shape(X)}, points {_ops._shape(p)}, "
                             f"image points {_ops._shape(uv)}, intrinsics {_ops._shape(K)}, weights "
                             f"{_ops._shape(weight)}") from None
        return tuple(batch), (per_point[-1],)

    # ------------------------------------------------------------------ Jacobians of exp
    def jl(self, v):
        """Left Jacobian: exp(v + d) ~ exp(jl(v) d) exp(v)."""
        return self._route["jl"](v)

    def jr(self, v):
        """Right Jacobian: exp(v + d) ~ exp(v) exp(jr(v) d); jr(v) = jl(-v)."""
        return self._route["jr"](v)

    def jl_inv(self, v):
        """Inverse of the left Jacobian."""
        return self._route["jl_inv"](v)

    def jr_inv(self, v):
        """Inverse of the right Jacobian."""
        return self._route["jr_inv"](v)

    # ------------------------------------------------------------------ derived operations
    @_autocast.policy
    def retract(self, X: torch.Tensor, d: torch.Tensor, side: str = "left") -> torch.Tensor:
        """exp(d) X (side="left", the convention of act_jacobian's default) or X exp(d)
        (side="right")."""
        if side == "left":
            return self.compose(self.exp(d), X)
        if side == "right":
            return self.compose(X, self.exp(d))
        raise ValueError(f'{self.name}.retract: side must be "left" or "right", got {side!r}')

    @_autocast.policy
    def interpolate(self, X: torch.Tensor, Y: torch.Tensor, t) -> torch.Tensor:
        """exp(t log(Y X^-1)) X (eq 7); t a float or a tensor broadcasting over the batch."""
        d = self.log(self.compose(Y, self.inv(X)))
        if isinstance(t, torch.Tensor):
            t = t.to(d.dtype).unsqueeze(-1)
        return self.compose(self.exp(d * t), X)

    # ------------------------------------------------------------------ elements
    def identity(self, *batch, dtype=None, device=None) -> torch.Tensor:
        batch = _batch_tuple(batch)
        n = self.matrix_size
        eye = torch.eye(n, dtype=dtype or torch.get_default_dtype(), device=device)
        return eye.expand(batch + (n, n)).clone()

    def random(self, *batch, generator: Optional[torch.Generator] = None, dtype=None, device=None) -> torch.Tensor:
        """Random valid elements. Rotations are uniform (Haar) on SO(2)/SO(3); translations
        ~ N(0, I); log-scales lambda ~ N(0, 0.5^2); Aff2 and SL3 are exp of N(0, 0.25^2 I)
        tangents (so they have a real principal logarithm)."""
        return _random(self, _batch_tuple(batch), generator, dtype or torch.get_default_dtype(), device)

    @_autocast.policy
    def is_valid(self, X: torch.Tensor, atol: Optional[float] = None) -> torch.Tensor:
        """Bool tensor over the batch: X is on the group within atol (orthogonality and
        det = +1 of the rotation block, det = 1 for SL3, det > 0 for Aff2, structural rows)."""
        _ops.check_matrix(self.info, "is_valid", X)
        return _checking.validity(self.info, X, atol)[0]

    @_autocast.policy
    def project(self, M: torch.Tensor) -> torch.Tensor:
        """Nearest valid element: rotation block by SVD (det +1), structural rows restored,
        SL3 by scaling to det 1 (either sign of det)."""
        _ops.check_matrix(self.info, "project", M, "matrix")
        return _project(self, M)


_is_functorch_wrapped = torch._C._functorch.is_functorch_wrapped_tensor
# torch.compile traces the registered ops (their fake kernels); the functorch checks are for eager
_compiling = torch.compiler.is_compiling
_transforms_active = torch._C._are_functorch_transforms_active
_peek_interpreter = torch._C._functorch.peek_interpreter_stack
_coerce_interpreter = torch._functorch.pyfunctorch.coerce_cinterpreter
_VMAP = torch._C._functorch.TransformType.Vmap
_any_autocast = _autocast.any_enabled


def _fused_serves(grad, *ts):
    """A fused op (the normal equations) serves this call. Without gradients: wherever a
    registered op does (_registered_op_serves: under vmap through its batching kernel). With
    gradients (its autograd.Function): outside torch.func transforms, forward-mode AD and
    torch.compile, which it has no formulas for; those calls compose differentiable ops."""
    if not grad:
        return _registered_op_serves(*ts)
    if _compiling() or forward_ad._current_level >= 0:
        return False
    return not any(_is_functorch_wrapped(t) for t in ts)


class _FusedNormalEquations(torch.autograd.Function):
    """A fused normal-equations op (act_normal_equations, project_normal_equations: the op
    table's fused_backward ops) and its C++ first-order backward, from the gradients of the three
    sums (JtWJ, JtWr, cost; project's count has none). A backward that must itself be
    differentiable (grad mode on inside it: create_graph=True) differentiates the composed
    formulas instead, recomputed from the saved inputs."""

    @staticmethod
    def forward(ctx, group, name, *inputs):
        out = getattr(group._ops, name)(*inputs)
        ctx.group, ctx.op_name = group, name
        ctx.save_for_backward(*inputs)
        ctx.mark_non_differentiable(*out[3:])
        return out

    @staticmethod
    def backward(ctx, gH, gg, gc, *_count):
        inputs = ctx.saved_tensors
        group, needs = ctx.group, ctx.needs_input_grad[2:]
        if not torch.is_grad_enabled():
            return (None, None) + tuple(getattr(group._ops, ctx.op_name + "_backward")(*inputs, gH, gg, gc))
        wanted = [t for t, need in zip(inputs, needs) if need]
        with torch.enable_grad():
            out = getattr(group, f"_{ctx.op_name}_composed")(*inputs)
        grads = iter(torch.autograd.grad(out[:3], wanted, (gH, gg, gc), create_graph=True, allow_unused=True))
        return (None, None) + tuple(next(grads) if need else None for need in needs)


def _registered_op_serves(*ts):
    """The registered op serves this call on CPU / meta tensors: plain tensors outside any
    transform, tensors under vmap only (the op's batching kernel, torchlie/_ops.py, folds the
    vmapped dimensions; outside autocast), and under torch.compile unless a differentiating
    transform is being traced."""
    if _compiling():
        return not _compiled_differentiating()
    if forward_ad._current_level >= 0:
        return False
    for t in ts:
        if _is_functorch_wrapped(t):
            return all(_only_vmapped(u) for u in ts) and not _any_autocast()
    return True


def _differentiating(*ts):
    """A differentiating transform or forward-mode AD is active (eager or being compiled)."""
    return _compiled_differentiating() if _compiling() else _transformed(*ts)


def _transformed(*ts):
    """Inside a differentiating torch.func transform (grad, vjp, jacrev, jacfwd, jvp, hessian,
    ...) or a forward-mode AD dual level: the reference path's torch ops serve these (every
    transform and AD mode of every torch op, to any order); the registered C++ ops do not. Plain
    vmap (nested too) stays on the registered ops, whose batching rules (torchlie/_ops.py) fold
    the vmapped dimensions into the op's batch."""
    return forward_ad._current_level >= 0 or not all(_only_vmapped(t) for t in ts)


def _compiled_differentiating():
    """Under torch.compile: the innermost torch.func transform being traced differentiates (grad,
    vjp, jacrev, jacfwd, jvp, ...; anything but vmap). Dynamo folds both calls to constants (the
    eager wrapper checks of _transformed are not traceable). A differentiating transform under a
    vmap (jacrev(vmap(f))) is not seen here (only the innermost transform is traceable): the
    registered op's batching rule runs and the C++ autograd then raises PyTorch's RuntimeError
    "cannot use C++ torch::autograd::Function with functorch transforms"."""
    if not _transforms_active():
        return False
    return _coerce_interpreter(_peek_interpreter()).key() != _VMAP


def _router(G: "LieGroup", name: str, kind: Optional[str] = None):
    """The one router of every op: check mode's validation of group-element arguments, then the
    registered op on CPU / meta tensors (C++ kernels and C++ autograd; the ops' AutocastCPU kernels
    apply the autocast policy of torchlie/_autocast.py), else the autocast policy (inside autocast
    the floating inputs go to float32, or float64 if one is, and the rest runs with autocast off),
    the argument checks and the reference path -- an autograd.Function when gradients are needed,
    the plain torch ops under a torch.func transform (eager or being compiled) or forward-mode AD.
    The plain path pays nothing for autocast. kind: the Jacobian kind (jl, jr, jl_inv, jr_inv) of
    the jacobian op."""
    g, op = G.info, OPS[name]
    fwd = getattr(G._ops, name)
    fn = G._fn[kind or name]
    tfn = G._transform_fn[kind or name]
    ref_fwd = getattr(ref, kind or name)
    check_elements = _checking.check_elements
    elements = op.elements
    if kind is not None:
        index = JACOBIAN_KINDS.index(kind)

        def route(v):
            # the common cases first (_registered_op_serves)
            if v.device.type in _NATIVE and _registered_op_serves(v):
                return fwd(v, index)
            if _any_autocast() and _autocast.active(v.device.type):
                return _autocast.call(route, (v,))
            transformed = _differentiating(v)
            if v.device.type in _NATIVE:
                if not transformed:
                    return fwd(v, index)
                if not _compiling() and _transforms.serves():
                    return tfn.apply(v)
            _ops.validate(g, op, (v, index), kind)
            return fn.apply(v) if _needs_grad(v) and not transformed else ref_fwd(g, v)
    elif len(op.args) == 1:
        def route(x):
            if elements and _checking.enabled and _checking.is_enabled():
                check_elements(g, name, x)
            if x.device.type in _NATIVE and _registered_op_serves(x):
                return fwd(x)
            if _any_autocast() and _autocast.active(x.device.type):
                return _autocast.call(route, (x,))
            transformed = _differentiating(x)
            if x.device.type in _NATIVE:
                if not transformed:
                    return fwd(x)
                if not _compiling() and _transforms.serves():
                    return tfn.apply(x)
            _ops.validate(g, op, (x,))
            return fn.apply(x) if _needs_grad(x) and not transformed else ref_fwd(g, x)
    else:
        def route(X, b):
            if X.device != b.device:
                _ops.check_pair(g, name, X, b)
            if _checking.enabled and _checking.is_enabled():
                for i in elements:
                    check_elements(g, name, (X, b)[i])
            if X.device.type in _NATIVE and _registered_op_serves(X, b):
                return fwd(X, b)
            if _any_autocast() and _autocast.active(X.device.type):
                return _autocast.call(route, (X, b))
            transformed = _differentiating(X, b)
            if X.device.type in _NATIVE:
                if not transformed:
                    return fwd(X, b)
                if not _compiling() and _transforms.serves():
                    return tfn.apply(X, b)
            _ops.validate(g, op, (X, b))
            return fn.apply(X, b) if _needs_grad(X, b) and not transformed else ref_fwd(g, X, b)
    route.__name__ = route.__qualname__ = f"{g.name}.{kind or name}"
    return route


def _group_by_name(name):
    """The module-level group object torchlie.<name> (what a pickled group object loads as)."""
    import torchlie

    return getattr(torchlie, name)


def _batch_tuple(batch):
    if len(batch) == 1 and isinstance(batch[0], (tuple, list, torch.Size)):
        batch = tuple(batch[0])
    return tuple(int(b) for b in batch)


def _random(G: LieGroup, batch, generator, dtype, device):
    g = G.info
    n, r = g.matrix_size, g.rotation_block
    kw = dict(generator=generator, dtype=dtype, device=device)
    if g.random_by_exp:
        return G.exp(0.25 * torch.randn(batch + (g.dof,), **kw))
    X = torch.zeros(batch + (n, n), dtype=dtype, device=device)
    if r == 2:
        th = (2 * torch.rand(batch, **kw) - 1) * math.pi
        c, s = torch.cos(th), torch.sin(th)
        X[..., 0, 0], X[..., 0, 1], X[..., 1, 0], X[..., 1, 1] = c, -s, s, c
    else:
        q = torch.randn(batch + (4,), **kw)
        q = q / q.norm(dim=-1, keepdim=True)
        w, x, y, z = q.unbind(-1)
        X[..., 0, 0], X[..., 0, 1], X[..., 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
        X[..., 1, 0], X[..., 1, 1], X[..., 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
        X[..., 2, 0], X[..., 2, 1], X[..., 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    if n > r:
        X[..., :r, r] = torch.randn(batch + (r,), **kw)
        X[..., r, r] = 1
        if g.last_row == "scale":
            X[..., r, r] = torch.exp(-0.5 * torch.randn(batch, **kw))
    return X


def _project(G: LieGroup, M):
    g = G.info
    n, r = g.matrix_size, g.rotation_block
    if g.determinant == "unit":
        det = torch.linalg.det(M)
        scale = det.sign() * det.abs().pow(1.0 / 3)
        return M / scale[..., None, None]
    # a non-finite element stays non-finite in its own slot and does not abort the batched SVD
    finite = torch.isfinite(M).all(dim=(-2, -1), keepdim=True)
    if M.device.type != "meta" and not bool(finite.all()):
        eye = torch.eye(n, dtype=M.dtype, device=M.device)
        return torch.where(finite, _project(G, torch.where(finite, M, eye)), M.new_tensor(float("nan")))
    X = M.clone()
    if r:
        U, _, Vh = torch.linalg.svd(M[..., :r, :r])
        d = torch.linalg.det(U @ Vh)
        D = torch.ones(M.shape[:-2] + (r,), dtype=M.dtype, device=M.device)
        D[..., -1] = d
        X[..., :r, :r] = U @ (D[..., :, None] * Vh)
    if g.last_row != "none":
        X[..., n - 1, : n - 1] = 0
        if g.last_row == "scale":
            X[..., n - 1, n - 1] = M[..., n - 1, n - 1].abs().clamp_min(torch.finfo(M.dtype).tiny)
        else:
            X[..., n - 1, n - 1] = 1
    return X

"""The CPU path of the differentiating torch.func transforms and of forward-mode AD.

Inside ``torch.func.grad`` / ``vjp`` / ``jacrev`` / ``jvp`` / ``jacfwd`` / ``hessian`` or a
``torch.autograd.forward_ad`` dual level, an op on CPU tensors runs through the
torch.autograd.Function of this module (the C++ Autograd kernels serve plain eager code; PyTorch's
transforms cannot enter a C++ torch::autograd::Function):

* forward: the registered C++ op, called below autograd;
* jvp (forward mode): the tangent formulas below, written with the registered C++ ops (jr, jr_inv,
  inv, adjoint_apply, ..., the C++ Jacobian backward) and small matrix products. Each is the
  transpose of the op's backward formula (docs/api.md, "Backward formulas"), so forward and
  reverse mode give one derivative; e.g. exp: dX = X hat(jr(v) dv), log: dv = jr_inv(v)
  vee(X^-1 dX);
* backward: the C++ backward op; with grad mode on (a transform or create_graph=True needing a
  differentiable backward) the reference path's backward formula of torch ops;
* vmap: generate_vmap_rule, which runs the above under vmap (the registered ops' batching kernels
  fold the vmapped dimensions into the op's batch).

A tangent formula whose operands still carry an outer transform's wrapper (jacrev(jacfwd(f)))
runs torch.func.jvp of the reference path instead, which every transform differentiates to any
order. Under two or more forward-mode levels (jacfwd(jacfwd(f))) the router does not use these
Functions at all (serves()).
"""
from __future__ import annotations

import torch

from . import reference as ref
from ._ops import _camel
from ._optable import JACOBIAN_KINDS, OPS
from .reference._common import consts, mv

_is_wrapped = torch._C._functorch.is_functorch_wrapped_tensor
_is_batched = torch._C._functorch.is_batchedtensor
_unwrap = torch._C._functorch.get_unwrapped
_BelowAutograd = torch._C._AutoDispatchBelowAutograd
_transforms_active = torch._C._are_functorch_transforms_active
_unwrap_for_grad = torch._C._functorch._unwrap_for_grad
_maybe_get_level = torch._C._functorch.maybe_get_level


def only_vmapped(t):
    """t carries no functorch wrapper but vmap's."""
    while _is_wrapped(t):
        if not _is_batched(t):
            return False
        t = _unwrap(t)
    return True


_JVP_TRANSFORM = torch._C._functorch.TransformType.Jvp
_GRAD_TRANSFORM = torch._C._functorch.TransformType.Grad
_interpreters = torch._functorch.pyfunctorch.retrieve_all_functorch_interpreters


def serves():
    """These Functions serve the call: at most one torch.func forward-mode level (jvp, jacfwd) is
    active. PyTorch differentiates an autograd.Function's jvp under an outer functorch jvp level
    as a constant (jacfwd(jacfwd(f)) through one comes out zero, pytorch/pytorch#197867), so under
    nested forward-mode levels the ops take the reference path's torch ops instead."""
    return sum(i.key() == _JVP_TRANSFORM for i in _interpreters()) <= 1


def _below_current_level(ts):
    """The operands of a jvp or backward as its formulas take them: unwrapped from the current
    torch.func.jvp / grad level (the jvp or backward runs at that level with its operands wrapped
    for it; the level's wrapping of the formulas' results is functorch's, as for any op run at
    that level) and from the levels that have closed (vjp and jacrev call the backward after
    their grad level has closed: its wrappers are inert)."""
    stack = _interpreters() if _transforms_active() else []
    live = {i.level() for i in stack}
    current = stack[-1].level() if stack and stack[-1].key() in (_JVP_TRANSFORM, _GRAD_TRANSFORM) else None
    return tuple(t if t is None else _strip(t, live, current) for t in ts)


def _strip(t, live, current):
    while _is_wrapped(t) and not _is_batched(t):
        level = _maybe_get_level(t)
        if level == current:
            t = _unwrap_for_grad(t, level)
        elif level not in live:
            t = _unwrap(t)
        else:
            break
    return t


def _plain(ts):
    """No operand carries a differentiating transform's wrapper (plain, dual or vmapped)."""
    return all(t is None or only_vmapped(t) for t in ts)


class _Native:
    """The registered C++ ops of one group. forward / backward call them below autograd (a
    forward_ad dual operand's tangent is ignored there: the Function's jvp supplies the output's
    tangent; vmapped operands go through the ops' batching kernels). The tangent formulas call
    them the same way, or, where an operand requires grad (reverse mode through a tangent:
    autograd.grad of a forward_ad tangent), the reference path's function of the same name."""

    def __init__(self, g, group_ops):
        self._g = g
        self._ops = group_ops
        key = g.key
        ns = torch.ops.torchlie
        self._backward = {name: getattr(ns, f"{key}_{name}_backward").default
                          for name, op in OPS.items() if op.backward is not None}

    def __call__(self, name, *args):
        if torch.is_grad_enabled() and any(isinstance(a, torch.Tensor) and a.requires_grad for a in args):
            # reverse mode through the tangent: the reference path's torch ops, which autograd
            # records (the C++ ops' Autograd kernels refuse forward_ad dual operands)
            if name == "jacobian":
                return getattr(ref, JACOBIAN_KINDS[args[1]])(self._g, args[0])
            return getattr(ref, name)(self._g, *args)
        return self.forward(name, *args)

    def forward(self, name, *args):
        with _BelowAutograd():
            return getattr(self._ops, name)(*args)

    def backward(self, name, *args):
        with _BelowAutograd():
            return self._backward[name](*args)


# The generator-table maps as matrix products over the flattened generators (k, n*n): einsum, flatten
# and unflatten have no batching rule under torch.autograd.functional.jacobian(strategy="forward-mode",
# vectorize=True), whose legacy vmap runs the tangent formulas.
def _flat(M):
    return M.reshape(M.shape[:-2] + (M.shape[-2] * M.shape[-1],))


def _square(x, n):
    return x.reshape(x.shape[:-1] + (n, n))


def _generators(g, like):
    G, nrm, _ = consts(g, like.dtype, like.device)
    return G, G.flatten(-2), nrm


def _hat(g, v):
    _, Gf, _ = _generators(g, v)
    n = g.matrix_size
    return _square(v @ Gf, n)


def _vee(g, M):
    _, Gf, nrm = _generators(g, M)
    return (_flat(M) @ Gf.mT) / nrm


def _vee_star(g, w):
    _, Gf, nrm = _generators(g, w)
    n = g.matrix_size
    return _square((w / nrm) @ Gf, n)


def _hat_transpose(g, B):
    """The adjoint of hat: <hat(w), B> = w . hat^T(B), (hat^T B)_k = <G_k, B>."""
    _, Gf, _ = _generators(g, B)
    return _flat(B) @ Gf.mT


def _sum(*terms):
    out = None
    for t in terms:
        if t is not None:
            out = t if out is None else out + t
    return out


def _point_tangent(g, X, p, dX, dp):
    """(q = X ph, dq, Euclidean?) for act and act_jacobian: ph = [p; 1] for a Euclidean point
    (dph = [dp; 0]), p itself for a homogeneous one, as in the reference path's act."""
    q, ph, euclidean = ref._hom(g, X, p)
    dph = dp if dp is None or not euclidean else torch.cat([dp, torch.zeros_like(dp[..., :1])], -1)
    dq = _sum(None if dX is None else mv(dX, ph), None if dph is None else mv(X, dph))
    return q, dq, euclidean


def _generator_columns(g, q):
    """M (..., n, k) with columns G_k q."""
    G = _generators(g, q)[0]
    return (G @ q[..., None, :, None])[..., 0].mT


# ------------------------------------------------------------------ tangent formulas
# jvp(g, C, saved, tangents): saved = the op's inputs followed by its output; tangents = one per
# input (None for an input without a tangent). C calls the registered C++ ops.
def _exp_jvp(g, C, saved, tangents):
    v, X = saved
    (dv,) = tangents
    return X @ _hat(g, mv(C("jacobian", v, 1), dv))


def _log_jvp(g, C, saved, tangents):
    X, v = saved
    (dX,) = tangents
    return mv(C("jacobian", v, 3), _vee(g, C("inv", X) @ dX))


def _inv_jvp(g, C, saved, tangents):
    _, Y = saved
    (dX,) = tangents
    return -(Y @ dX @ Y)


def _compose_jvp(g, C, saved, tangents):
    X, Y, _ = saved
    dX, dY = tangents
    return _sum(None if dX is None else dX @ Y, None if dY is None else X @ dY)


def _act_jvp(g, C, saved, tangents):
    X, p, _ = saved
    q, dq, euclidean = _point_tangent(g, X, p, *tangents)
    if not euclidean:
        return dq
    d = g.point_dim
    qd, dqd = q[..., d:], dq[..., d:]
    return dq[..., :d] / qd - q[..., :d] * dqd / (qd * qd)


def _act_jacobian_jvp(g, C, saved, tangents):
    X, p, _ = saved
    q, dq, euclidean = _point_tangent(g, X, p, *tangents)
    dM = _generator_columns(g, dq)
    if not euclidean:
        return dM
    # J = M_a / q_d - q_a M_d / q_d^2 with M = [G_1 q | ... | G_k q], a = 0..d-1
    d = g.point_dim
    M = _generator_columns(g, q)
    qa, qd = q[..., :d, None], q[..., d:, None]
    dqa, dqd = dq[..., :d, None], dq[..., d:, None]
    Ma, Md, dMa, dMd = M[..., :d, :], M[..., d:, :], dM[..., :d, :], dM[..., d:, :]
    q2 = qd * qd
    return (dMa / qd - Ma * dqd / q2 - (dqa * Md + qa * dMd) / q2 + 2 * qa * Md * dqd / (q2 * qd))


def _frame_tangent(C, X, dX):
    """E = dX X^-1: d(X B X^-1) = [E, X B X^-1]."""
    return dX @ C("inv", X)


def _commutator_vee(g, E, M):
    return _vee(g, E @ M - M @ E)


def _adjoint_jvp(g, C, saved, tangents):
    # column j of Adj_X is vee(M_j), M_j = X G_j X^-1 = hat(Adj_X e_j): d vee(M_j) = vee([E, M_j])
    X, A = saved
    (dX,) = tangents
    E = _frame_tangent(C, X, dX)[..., None, :, :]
    return _commutator_vee(g, E, _hat(g, A.mT)).mT


def _adjoint_apply_jvp(g, C, saved, tangents):
    X, a, out = saved
    dX, da = tangents
    d_frame = None if dX is None else _commutator_vee(g, _frame_tangent(C, X, dX), _hat(g, out))
    return _sum(d_frame, None if da is None else C("adjoint_apply", X, da))


def _adjoint_transpose_apply_jvp(g, C, saved, tangents):
    # (dAdj^T w)_j = <W, [E, M_j]> = <E^T W - W E^T, M_j> = (Adj^T hat^T(E^T W - W E^T))_j, W = vee*(w)
    X, w, _ = saved
    dX, dw = tangents
    frame = None
    if dX is not None:
        E, W = _frame_tangent(C, X, dX), _vee_star(g, w)
        frame = _hat_transpose(g, E.mT @ W - W @ E.mT)
    return C("adjoint_transpose_apply", X, _sum(frame, dw))


def _jacobian_jvp(kind):
    index = JACOBIAN_KINDS.index(kind)

    def jvp(g, C, saved, tangents):
        # dJ_ab = grad_v J_ab . dv: the C++ Jacobian backward with the k^2 unit cotangents, in one
        # call over a batch of k^2 copies of v
        v, J = saved
        (dv,) = tangents
        k = g.dof
        basis = torch.eye(k * k, dtype=v.dtype, device=v.device).reshape((k * k,) + (1,) * (v.dim() - 1) + (k, k))
        vs = v.expand((k * k,) + tuple(v.shape))
        cotangents = basis.expand((k * k,) + tuple(J.shape)).contiguous()
        if torch.is_grad_enabled() and (v.requires_grad or dv.requires_grad):
            # reverse mode through the tangent: the backward formula of torch ops
            grads = ref.jacobian_backward(g, vs, cotangents, kind)
        else:
            grads = C.backward("jacobian", vs, cotangents, index)
        dJ = (grads * dv).sum(-1)  # (k^2, ...)
        dJ = dJ.movedim(0, -1)
        return dJ.reshape(dJ.shape[:-1] + (k, k))

    return jvp


_JVP = {"exp": _exp_jvp, "log": _log_jvp, "inv": _inv_jvp, "compose": _compose_jvp, "act": _act_jvp,
        "act_jacobian": _act_jacobian_jvp, "adjoint": _adjoint_jvp, "adjoint_apply": _adjoint_apply_jvp,
        "adjoint_transpose_apply": _adjoint_transpose_apply_jvp}
_JVP.update({kind: _jacobian_jvp(kind) for kind in JACOBIAN_KINDS})


def _first_order(operands):
    """No gradient of the backward's result is needed, so the C++ backward op serves: the
    operands (as _below_current_level gives them) carry no other transform's wrapper and, where
    grad mode is on (create_graph=True, or the level of a torch.func transform), none requires
    grad."""
    if not _plain(operands):
        return False
    return not (torch.is_grad_enabled() and any(t.requires_grad for t in operands))


def _missing_jvp(g, name):
    def jvp(*args):
        raise NotImplementedError(f"{g.name}.{name}: forward-mode AD (torch.func.jvp, jacfwd, forward_ad) has no "
                                  f"tangent formula for this op")
    return jvp


def _reference_jvp(g, name, saved, tangents, n_inputs):
    """The tangent by torch.func.jvp of the reference path (operands under an outer transform)."""
    primals = tuple(saved[:n_inputs])
    tangents = tuple(torch.zeros_like(p) if t is None else t for p, t in zip(primals, tangents))
    f = getattr(ref, name)
    return torch.func.jvp(lambda *a: f(g, *a), primals, tangents)[1]


def _reference_backward(g, name, saved, grad):
    if name in JACOBIAN_KINDS:
        return ref.jacobian_backward(g, saved[0], grad, name)
    return getattr(ref, name + "_backward")(g, *saved, grad)


def _native_backward(C, name, saved, grad):
    if name in JACOBIAN_KINDS:
        return C.backward("jacobian", saved[0], grad, JACOBIAN_KINDS.index(name))
    return C.backward(name, *saved, grad)


def _function(g, C, name, backward_kind, n_inputs):
    jvp_formula = _JVP.get(name, _missing_jvp(g, name))
    forward_op = "jacobian" if name in JACOBIAN_KINDS else name
    extra = (JACOBIAN_KINDS.index(name),) if name in JACOBIAN_KINDS else ()

    def backward_saved(inputs, output):
        # what the op's backward takes (the same as the C++ Function, csrc/library/autograd.cpp)
        if backward_kind == "saves_output":
            return inputs + (output,)
        if backward_kind == "inv":
            return (output,)
        return inputs

    class Fn(torch.autograd.Function):
        generate_vmap_rule = True

        @staticmethod
        def forward(*inputs):
            return C.forward(forward_op, *inputs, *extra)

        @staticmethod
        def setup_context(ctx, inputs, output):
            saved = tuple(inputs) + (output,)
            ctx.save_for_forward(*saved)
            ctx.save_for_backward(*saved)

        @staticmethod
        def jvp(ctx, *tangents):
            saved = ctx.saved_tensors
            operands = _below_current_level(saved + tangents)
            if _plain(operands) or name not in _JVP:
                return jvp_formula(g, C, operands[:len(saved)], operands[len(saved):])
            return _reference_jvp(g, name, saved, tangents, n_inputs)

        @staticmethod
        def backward(ctx, grad):
            saved = ctx.saved_tensors
            bsaved = backward_saved(saved[:n_inputs], saved[n_inputs])
            operands = _below_current_level(bsaved + (grad,))
            if _first_order(operands):
                return _native_backward(C, name, operands[:-1], operands[-1])
            return _reference_backward(g, name, bsaved, grad)

    Fn.__name__ = Fn.__qualname__ = f"{g.name}{_camel(name)}Transformed"
    return Fn


def build_transform_functions(g, group_ops):
    """The Functions of one group's differentiable ops on the transform path, as a dict name ->
    Function; the jacobian op has one per kind (jl, jr, jl_inv, jr_inv)."""
    C = _Native(g, group_ops)
    fns = {}
    for name, op in OPS.items():
        if op.backward is None:
            continue
        n_inputs = sum(a != "jacobian_kind" for a in op.args)
        for fname in (JACOBIAN_KINDS if op.backward == "jacobian" else (name,)):
            fns[fname] = _function(g, C, fname, op.backward, n_inputs)
    return fns

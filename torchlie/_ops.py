"""Loads the C++ ops and, from the op table (torchlie/_optable.py), registers their fake kernels
and the kernel of ``torchlie::reference_backward`` and wraps each op of each group in a
torch.autograd.Function for the devices without C++ kernels.

Gradient routing (the design's choice, used for every op):
* CPU (and meta / fake tensors): the ops' Autograd kernels are C++ (csrc/library/autograd.cpp); a
  first-order backward calls the C++ ``<key>_<op>_backward`` op;
* a backward run with ``create_graph=True`` (so a higher-order graph is needed), or on a device
  without C++ kernels: the same backward formula written with differentiable torch ops in
  :mod:`torchlie.reference`, so double backward is exact, never silently zero. On CPU the C++
  backward reaches it through ``torchlie::reference_backward`` (registered below); elsewhere the
  autograd.Functions of :func:`build_functions` call it directly.
"""
from __future__ import annotations

import torch

from . import _C  # noqa: F401  (runs the TORCH_LIBRARY registrations)
from . import _autocast
from . import reference as ref
from ._groups import GROUPS, GroupInfo
from ._optable import FUNCTIONS, JACOBIAN_KINDS, OPS, Op

_NATIVE_DEVICES = ("cpu", "meta")
_compiling = torch.compiler.is_compiling


def _shape(t):
    s = tuple(t.shape)
    return "(" + ", ".join(str(x) for x in s) + ("," if len(s) == 1 else "") + ")"


_FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


def broadcast_shapes(*shapes):
    """torch.broadcast_shapes of concrete shapes, in pure Python: torch's costs 11-15 us a call in
    eager mode (three 2-d shapes; this one 1.7 us), as much as a small fused kernel, and the
    functions that broadcast several operands (the normal equations, solve_spd, the format
    conversions) call it on every call. Raises RuntimeError as torch's does; symbolic shapes
    (torch.compile) take torch's."""
    if _compiling():
        return torch.broadcast_shapes(*shapes)
    ndim = max((len(s) for s in shapes), default=0)
    out = [1] * ndim
    for s in shapes:
        offset = ndim - len(s)
        for i, n in enumerate(s):
            o = out[offset + i]
            if n != o:
                if o == 1:
                    out[offset + i] = n
                elif n != 1:
                    raise RuntimeError(f"shape mismatch: objects cannot be broadcast to a single shape: "
                                       f"{', '.join(str(tuple(x)) for x in shapes)}")
    return torch.Size(out)


# ------------------------------------------------------------------ validation (Python side)
# The C++ kernels validate their own inputs with the same messages; these run for the fake
# (meta) kernels and for the reference path on other devices.
def check_dtype(g: GroupInfo, op, t, what):
    if t.dtype not in _FLOATS:
        raise TypeError(f"{g.name}.{op}: expected a floating-point {what} (float16, bfloat16, float32 or "
                        f"float64), got {t.dtype}")


def check_tangent(g: GroupInfo, op, v, what="tangent"):
    check_dtype(g, op, v, what)
    if v.dim() < 1 or v.shape[-1] != g.dof:
        raise ValueError(f"{g.name}.{op}: expected a {what} of shape (..., {g.dof}), got {_shape(v)}")


def check_matrix(g: GroupInfo, op, X, what="group element"):
    check_dtype(g, op, X, what)
    n = g.matrix_size
    if X.dim() < 2 or X.shape[-1] != n or X.shape[-2] != n:
        raise ValueError(f"{g.name}.{op}: expected a {what} of shape (..., {n}, {n}), got {_shape(X)}")


def check_points(g: GroupInfo, op, p):
    check_dtype(g, op, p, "point")
    d, n = g.point_dim, g.matrix_size
    if p.dim() < 1 or p.shape[-1] not in (d, n):
        if d == n:
            raise ValueError(f"{g.name}.{op}: expected points of shape (..., {d}), got {_shape(p)}")
        raise ValueError(f"{g.name}.{op}: expected Euclidean points of shape (..., {d}) or homogeneous points "
                         f"of shape (..., {n}), got {_shape(p)}")
    return p.shape[-1]


def check_pair(g: GroupInfo, op, a, b):
    if a.dtype != b.dtype:
        raise TypeError(f"{g.name}.{op}: arguments must have the same dtype, got {a.dtype} and {b.dtype}")
    if a.device != b.device:
        raise ValueError(f"{g.name}.{op}: arguments must be on the same device, got {a.device} and {b.device}")


def broadcast_batch(g: GroupInfo, op, a, ta, b, tb):
    try:
        return broadcast_shapes(a.shape[: a.dim() - ta], b.shape[: b.dim() - tb])
    except RuntimeError:
        raise ValueError(f"{g.name}.{op}: batch shapes do not broadcast: {_shape(a)} and {_shape(b)}") from None


# the trailing (per-element) dimensions of each argument kind of the op table
_TRAILING = {"element": 2, "tangent": 1, "point": 1, "points": 2, "weights": 1, "image_points": 2,
             "intrinsics": 2}
_NORMAL_EQUATIONS = ("normal_equations", "projected_normal_equations")
# the trailing dimensions of each output kind of the differentiable ops
_OUT_TRAILING = {"element": 2, "tangent": 1, "point": 1, "point_jacobian": 2, "tangent_matrix": 2}


def validate(g: GroupInfo, op: Op, args, name=None):
    """The checks of op's arguments by their kinds (the same as the C++ kernels'): shapes, dtypes,
    one device and dtype for two tensor operands, broadcastable batch shapes. Returns the
    broadcast batch shape of the tensor operands and the point dimension (or None)."""
    name = name or op.name
    pd = None
    trailing = []
    for a, kind in zip(args, op.args):
        if kind == "element":
            check_matrix(g, name, a)
        elif kind == "tangent":
            check_tangent(g, name, a)
        elif kind == "point":
            pd = check_points(g, name, a)
        else:
            continue
        trailing.append(_TRAILING[kind])
    if len(trailing) == 2:
        X, b = args[0], args[1]
        check_pair(g, name, X, b)
        batch = broadcast_batch(g, name, X, trailing[0], b, trailing[1])
    else:
        batch = tuple(args[0].shape[: args[0].dim() - trailing[0]])
    return batch, pd


def output_shape(g: GroupInfo, op: Op, batch, pd):
    k, n = g.dof, g.matrix_size
    return batch + {"element": (n, n), "tangent": (k,), "point": (pd,), "point_jacobian": (pd, k),
                    "tangent_matrix": (k, k)}[op.out]


def check_gradient(g: GroupInfo, op, first, grad, shape):
    check_dtype(g, op, grad, "gradient")
    if grad.device != first.device:
        raise ValueError(f"{g.name}.{op}: arguments must be on the same device, got {first.device} and {grad.device}")
    if tuple(grad.shape) != tuple(shape):
        raise ValueError(f"{g.name}.{op}: expected a gradient of shape {_shape_of(shape)}, got {_shape(grad)}")


def _shape_of(shape):
    s = tuple(shape)
    return "(" + ", ".join(str(x) for x in s) + ("," if len(s) == 1 else "") + ")"


def validate_backward(g: GroupInfo, op: Op, args):
    """The checks of the backward op torchlie::<key>_<op>_backward's arguments (the same as the
    C++ kernels'): the saved tensors as the forward op's inputs (and output) with one dtype and
    device and matching batch shapes, the gradient of exactly the forward output's shape."""
    name = op.name + "_backward"
    kind = op.backward
    if kind == "saves_output":  # (input, output, grad)
        x, y, grad = args
        batch, pd = validate(g, op, (x,), name)
        out = output_shape(g, op, batch, pd)
        (check_matrix if op.out == "element" else check_tangent)(g, name, y)
        check_pair(g, name, x, y)
        if tuple(y.shape) != out:
            raise ValueError(f"{g.name}.{name}: expected a {'group element' if op.out == 'element' else 'tangent'} "
                             f"with the batch shape {_shape_of(batch)}, got {_shape(y)}")
        check_gradient(g, name, x, grad, out)
    elif kind == "inv":  # (output Y, grad)
        Y, grad = args
        check_matrix(g, name, Y)
        check_gradient(g, name, Y, grad, Y.shape)
    elif kind == "jacobian":  # (v, grad, kind)
        v, grad, jkind = args
        if not 0 <= jkind < len(JACOBIAN_KINDS):
            raise ValueError(f"{g.name}.{name}: kind must be 0..3")
        batch, pd = validate(g, op, (v, jkind), name)
        check_gradient(g, name, v, grad, output_shape(g, op, batch, pd))
    else:  # unary (X, grad) or binary (X, b, grad)
        *fwd_args, grad = args
        batch, pd = validate(g, op, tuple(fwd_args), name)
        check_gradient(g, name, fwd_args[0], grad, output_shape(g, op, batch, pd))


def normal_equations_shapes(g: GroupInfo, batch):
    """The shapes of a normal-equations op's three sums JtWJ, JtWr and the cost."""
    batch, k = tuple(batch), g.dof
    return batch + (k, k), batch + (k,), batch


def validate_normal_equations(g: GroupInfo, op: Op, args, name=None):
    """The checks of a fused normal-equations op's arguments (the same as its C++ kernel's): X a
    float32 / float64 group element, every operand of X's dtype and device, points (..., P, d) with
    X's batch shape, targets of the points' shape, image points (..., P, d - 1), intrinsics
    (..., d, d) and weights (..., P) exactly. name: the op named in the messages (default op's)."""
    name, d = name or op.name, g.point_dim
    X, p = args[0], args[1]
    check_matrix(g, name, X)
    if X.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"{g.name}.{name}: expected float32 or float64, got {X.dtype}")
    for t in args[1:]:
        check_pair(g, name, X, t)
    batch = tuple(X.shape[:-2])
    if p.dim() != X.dim() or p.shape[-1] != d or tuple(p.shape[:-2]) != batch:
        raise ValueError(f"{g.name}.{name}: expected points of shape (..., P, {d}) with the batch shape of X "
                         f"{_shape(X)}, got {_shape(p)}")
    per_point = tuple(p.shape[:-1])
    expected = {"points": tuple(p.shape), "image_points": per_point + (d - 1,), "intrinsics": batch + (d, d),
                "weights": per_point}
    what = {"points": "targets", "image_points": "image points", "intrinsics": "intrinsics", "weights": "weights"}
    for t, kind in zip(args[2:], op.args[2:]):
        if tuple(t.shape) != expected[kind]:
            raise ValueError(f"{g.name}.{name}: expected {what[kind]} of shape {_shape_of(expected[kind])}, "
                             f"got {_shape(t)}")


def validate_normal_equations_backward(g: GroupInfo, op: Op, args):
    """The checks of a fused op's backward torchlie::<key>_<op>_backward (the same as its C++
    kernel's): the forward op's inputs as validate_normal_equations checks them, then one gradient
    of exactly each differentiable output's shape (of any floating dtype: the kernel converts
    it)."""
    n_in, name = len(op.args), op.name + "_backward"
    fwd, grads = args[:n_in], args[n_in:]
    validate_normal_equations(g, op, fwd, name)
    X = fwd[0]
    for grad, shape in zip(grads, normal_equations_shapes(g, X.shape[:-2])):
        check_gradient(g, name, X, grad, shape)


def validate_function(name, args):
    """The checks of a function of no group (torchlie::hartley_normalize, homography_dlt,
    solve_spd, solve_spd_backward; the same as its C++ kernel's, float16 / bfloat16 aside, which the public functions
    compute in float32): dtypes, one dtype and device, and exact shapes."""
    fn = f"torchlie.{name}"
    what = {"hartley_normalize": ("points",), "homography_dlt": ("points", "points", "weights"),
            "solve_spd": ("matrix", "right-hand side", "damping"),
            "solve_spd_backward": ("matrix", "damping", "solution", "gradient")}[name]
    for t, w in zip(args, what):
        if not isinstance(t, torch.Tensor) or t.dtype not in _FLOATS:
            raise TypeError(f"{fn}: expected float32 or float64 {w}, got "
                            f"{t.dtype if isinstance(t, torch.Tensor) else type(t).__name__}")
    for t in args[1:]:
        if t.dtype != args[0].dtype:
            raise TypeError(f"{fn}: arguments must have the same dtype, got {args[0].dtype} and {t.dtype}")
        if t.device != args[0].device:
            raise ValueError(f"{fn}: arguments must be on the same device, got {args[0].device} and {t.device}")
    if name == "hartley_normalize":
        (p,) = args
        if p.dim() < 2 or not 1 <= p.shape[-1] <= 8 or p.shape[-2] < 1:
            raise ValueError(f"{fn}: expected points of shape (..., P, d) with P >= 1 and 1 <= d <= 8, got {_shape(p)}")
    elif name == "homography_dlt":
        src, dst, w = args
        if src.dim() < 2 or src.shape[-1] != 2 or src.shape[-2] < 4:
            raise ValueError(f"{fn}: expected source points of shape (..., P, 2) with P >= 4, got {_shape(src)}")
        if dst.shape != src.shape:
            raise ValueError(f"{fn}: expected destination points of the source points' shape {_shape(src)}, "
                             f"got {_shape(dst)}")
        if w.shape != src.shape[:-1]:
            raise ValueError(f"{fn}: expected weights of shape {_shape_of(src.shape[:-1])}, got {_shape(w)}")
    else:
        A = args[0]
        if A.dim() < 2 or A.shape[-1] != A.shape[-2] or not 1 <= A.shape[-1] <= 16:
            raise ValueError(f"{fn}: expected square matrices of shape (..., k, k) with 1 <= k <= 16, got {_shape(A)}")
        expected = tuple(A.shape[:-1])
        for t, w in zip(args[1:], what[1:]):
            if tuple(t.shape) != expected:
                raise ValueError(f"{fn}: expected a {w} of shape {_shape_of(expected)}, got {_shape(t)}")


def _register_function_fakes():
    def fake(name):
        def kernel(*args):
            validate_function(name, args)
            for t in args:
                if t.dtype not in (torch.float32, torch.float64):
                    raise TypeError(f"torchlie.{name}: expected float32 or float64, got {t.dtype}")
            a = args[0]
            if name == "hartley_normalize":
                d = a.shape[-1]
                return a.new_empty(a.shape[:-2] + (d + 1, d + 1)), a.new_empty(a.shape)
            if name == "homography_dlt":
                return a.new_empty(a.shape[:-2] + (3, 3))
            if name == "solve_spd_backward":
                return a.new_empty(a.shape), a.new_empty(a.shape[:-1]), a.new_empty(a.shape[:-1])
            return args[1].new_empty(args[1].shape), a.new_empty(a.shape[:-2], dtype=torch.int32)
        return kernel

    for name in FUNCTIONS:
        torch.library.register_fake(f"torchlie::{name}")(fake(name))


# ------------------------------------------------------------------ fake kernels
def _register_fakes(g: GroupInfo):
    lib = f"torchlie::{g.key}_"

    def forward_fake(op):
        def fake(*args):
            if op.out in _NORMAL_EQUATIONS:
                validate_normal_equations(g, op, args)
                X = args[0]
                out = tuple(X.new_empty(shape) for shape in normal_equations_shapes(g, X.shape[:-2]))
                if op.out == "projected_normal_equations":
                    out += (X.new_empty(X.shape[:-2], dtype=torch.int64),)
                return out
            name = op.name
            if op.backward == "jacobian":
                kind = args[1]
                if not 0 <= kind < len(JACOBIAN_KINDS):
                    raise ValueError(f"{g.name}.jacobian: kind must be 0 (jl), 1 (jr), 2 (jl_inv) or 3 (jr_inv)")
                name = JACOBIAN_KINDS[kind]
            batch, pd = validate(g, op, args, name)
            return args[0].new_empty(output_shape(g, op, batch, pd))
        return fake

    def backward_fake(op):
        # the gradient of each differentiable input has that input's shape
        def fake(*args):
            validate_backward(g, op, args)
            if op.backward == "binary":
                X, b = args[0], args[1]
                return X.new_empty(X.shape), b.new_empty(b.shape)
            return args[0].new_empty(args[0].shape)
        return fake

    def fused_backward_fake(op):
        # the gradient of each input has that input's shape
        def fake(*args):
            validate_normal_equations_backward(g, op, args)
            return tuple(t.new_empty(t.shape) for t in args[:len(op.args)])
        return fake

    for op in OPS.values():
        torch.library.register_fake(lib + op.name)(forward_fake(op))
        if op.backward is not None:
            torch.library.register_fake(lib + op.name + "_backward")(backward_fake(op))
        if op.fused_backward:
            torch.library.register_fake(lib + op.name + "_backward")(fused_backward_fake(op))


class OpTable:
    """The registered forward OpOverloads of one group, looked up once (no per-call attribute
    walk), and the backward ops of the fused ops (their autograd.Functions call them); the other
    backward ops are called by the C++ Autograd kernels, not from Python."""

    def __init__(self, g: GroupInfo):
        ns = torch.ops.torchlie
        for name, op in OPS.items():
            setattr(self, name, getattr(ns, f"{g.key}_{name}").default)
            if op.fused_backward:
                setattr(self, name + "_backward", getattr(ns, f"{g.key}_{name}_backward").default)


def native(t: torch.Tensor) -> bool:
    return t.device.type in _NATIVE_DEVICES


def _camel(name):
    return "".join(w.title() for w in name.split("_"))


def _function(g: GroupInfo, op: Op, fwd, bwd, title):
    """The autograd.Function of one op on the reference path: forward fwd(g, *args), backward
    bwd(g, *saved, grad) with what the op's backward kind saves (the same as the C++ Function,
    csrc/library/autograd.cpp); the backward formulas are differentiable torch ops, so double
    backward works."""
    kind = op.backward

    class Fn(torch.autograd.Function):
        @staticmethod
        def forward(ctx, *args):
            y = fwd(g, *args)
            if kind == "saves_output":
                ctx.save_for_backward(args[0], y)
            elif kind == "inv":
                ctx.save_for_backward(y)
            else:
                ctx.save_for_backward(*args)
            return y

        @staticmethod
        def backward(ctx, grad):
            return bwd(g, *ctx.saved_tensors, grad)

    Fn.__name__ = Fn.__qualname__ = f"{g.name}{title}"
    return Fn


def build_functions(g: GroupInfo):
    """The autograd.Functions of one group for the devices without C++ kernels (the CPU path
    needs none: its Autograd kernels are C++), as a dict name -> Function; the jacobian op has
    one per kind (jl, jr, jl_inv, jr_inv)."""
    fns = {}
    for op in OPS.values():
        if op.backward == "jacobian":
            for kind in JACOBIAN_KINDS:
                fns[kind] = _function(g, op, getattr(ref, kind),
                                      lambda g, v, gJ, kind=kind: ref.jacobian_backward(g, v, gJ, kind),
                                      _camel(kind))
        elif op.backward is not None:
            fns[op.name] = _function(g, op, getattr(ref, op.name), getattr(ref, op.name + "_backward"),
                                     _camel(op.name))
    return fns


# ------------------------------------------------------------------ batching rules (torch.vmap)
# Each forward op has a FuncTorchBatched kernel: the vmapped dimensions become leading batch
# dimensions of the op's own batch (the ops broadcast their batch dimensions), one call for the
# whole vmapped batch, so the result is the direct call's bit for bit. The kernel does what
# torch.library.register_vmap's wrapper does (unwrap the operands batched at the current vmap
# level, run the rule with FuncTorchBatched excluded, wrap the output with its batch dimension)
# without its pytree walks over arguments and outputs, which cost more than the rule itself; the
# op's C++ kernel validates the unwrapped operands as in a direct call.
_FUNCTORCH = torch._C._functorch
_unwrap_batched = _FUNCTORCH._unwrap_batched
_add_batch_dim = _FUNCTORCH._add_batch_dim
_current_level = _FUNCTORCH.current_level
_ExcludeKeys = torch._C._ExcludeDispatchKeyGuard
_BATCHED = torch._C.DispatchKeySet(torch._C.DispatchKey.FuncTorchBatched)


def _sample(t, d):
    """An empty tensor of the shape, dtype and device of one sample of t (vmapped along d): what
    the op's checks see in a direct call on one sample."""
    return t.new_empty(t.shape[:d] + t.shape[d + 1:])


def _batched_kernel(op: Op, fwd):
    """The FuncTorchBatched kernel of forward op fwd. Unary ops (and jacobian, whose kind is an
    int) move the vmapped dimension to the front. Binary ops also pad a batched operand of lower
    batch rank with singleton dimensions after the vmapped one, so that broadcasting aligns the
    operands; the fused normal equations, which take operands of one batch shape, get the
    unbatched operands expanded."""
    if op.out in _NORMAL_EQUATIONS:
        tensors = [i for i, kind in enumerate(op.args) if kind in _TRAILING]

        def kernel(*args):
            level = _current_level()
            args = list(args)
            dims = {}
            for i in tensors:
                args[i], dims[i] = _unwrap_batched(args[i], level)
            with _ExcludeKeys(_BATCHED):
                batched = [i for i in tensors if dims[i] is not None]
                if not batched:
                    return fwd(*args)
                for i in batched:
                    args[i] = args[i].movedim(dims[i], 0)
                size = args[batched[0]].shape[0]
                for i in tensors:
                    if dims[i] is None:
                        args[i] = args[i].expand((size,) + tuple(args[i].shape))
                return tuple(_add_batch_dim(t, 0, level) for t in fwd(*args))
        return kernel

    if sum(kind in _TRAILING for kind in op.args) == 1:
        # one tensor operand, first (the jacobian kind, an int, follows it)
        t = _TRAILING[op.args[0]]

        def kernel(x, *rest):
            level = _current_level()
            x, d = _unwrap_batched(x, level)
            with _ExcludeKeys(_BATCHED):
                if d is None:
                    return fwd(x, *rest)
                if x.dim() <= t:  # a sample of too few dimensions: the direct call's error
                    return fwd(_sample(x, d), *rest)
                return _add_batch_dim(fwd(x.movedim(d, 0) if d else x, *rest), 0, level)
        return kernel

    ta, tb = (_TRAILING[kind] for kind in op.args)  # trailing (per-element) dimensions

    def kernel(a, b):
        level = _current_level()
        a, da = _unwrap_batched(a, level)
        b, db = _unwrap_batched(b, level)
        with _ExcludeKeys(_BATCHED):
            if da is None and db is None:
                return fwd(a, b)
            # batch ranks without the vmapped dimension
            ra = a.dim() - ta
            rb = b.dim() - tb
            if da is not None:
                ra -= 1
                if da:
                    a = a.movedim(da, 0)
            if db is not None:
                rb -= 1
                if db:
                    b = b.movedim(db, 0)
            if ra < 0 or rb < 0:  # a sample of too few dimensions: the direct call's error
                return fwd(a if da is None else _sample(a, 0), b if db is None else _sample(b, 0))
            if ra != rb:
                if ra < rb and da is not None:
                    a = a.reshape(a.shape[:1] + (1,) * (rb - ra) + a.shape[1:])
                elif rb < ra and db is not None:
                    b = b.reshape(b.shape[:1] + (1,) * (ra - rb) + b.shape[1:])
            return _add_batch_dim(fwd(a, b), 0, level)
    return kernel


def _batched_backward_kernel(op: Op, bwd):
    """The FuncTorchBatched kernel of backward op bwd (the transform path's backward under vmap,
    torchlie/_transforms.py). Every tensor operand gets the vmapped dimension in front, expanded
    where it is not batched (a gradient per sample, never summed over the vmapped dimension), and
    the operands of a binary op are padded with singleton dimensions after it to one batch rank,
    as the forward kernel does; the gradients lose the padding again."""
    # the kinds of the saved operands, then the gradient's (the forward output's)
    saved = {"saves_output": (op.args[0], op.out), "inv": (op.out,), "unary": (op.args[0],),
             "binary": op.args, "jacobian": (op.args[0],)}[op.backward]
    trailing = [_TRAILING[kind] for kind in saved] + [_OUT_TRAILING[op.out]]
    n_tensors = len(trailing)
    binary = op.backward == "binary"

    def kernel(*args):
        level = _current_level()
        args = list(args)
        dims = []
        for i in range(n_tensors):
            args[i], d = _unwrap_batched(args[i], level)
            dims.append(d)
        with _ExcludeKeys(_BATCHED):
            batched = [i for i in range(n_tensors) if dims[i] is not None]
            if not batched:
                return bwd(*args)
            for i in batched:
                args[i] = args[i].movedim(dims[i], 0)
            size = args[batched[0]].shape[0]
            for i in range(n_tensors):
                if dims[i] is None:
                    args[i] = args[i].expand((size,) + tuple(args[i].shape))
            ranks = [args[i].dim() - 1 - trailing[i] for i in range(n_tensors)]
            if min(ranks) < 0:  # a sample of too few dimensions: the direct call's error
                return bwd(*[_sample(a, 0) if i < n_tensors else a for i, a in enumerate(args)])
            top = max(ranks)
            shapes = [tuple(args[i].shape) for i in range(n_tensors)]
            for i in range(n_tensors):
                if ranks[i] < top:
                    args[i] = args[i].reshape(shapes[i][:1] + (1,) * (top - ranks[i]) + shapes[i][1:])
            out = bwd(*args)
            if binary:
                return tuple(_add_batch_dim(o.reshape(shapes[i]), 0, level) for i, o in enumerate(out))
            return _add_batch_dim(out.reshape(shapes[0]), 0, level)
    return kernel


_VMAP_LIB = torch.library.Library("torchlie", "IMPL")


def _register_vmaps(g: GroupInfo):
    for op in OPS.values():
        fwd = getattr(torch.ops.torchlie, f"{g.key}_{op.name}").default
        _VMAP_LIB.impl(f"{g.key}_{op.name}", _batched_kernel(op, fwd), "FuncTorchBatched")
        if op.backward is not None:
            bwd = getattr(torch.ops.torchlie, f"{g.key}_{op.name}_backward").default
            _VMAP_LIB.impl(f"{g.key}_{op.name}_backward", _batched_backward_kernel(op, bwd), "FuncTorchBatched")


for _g in GROUPS.values():
    _register_fakes(_g)
    _register_vmaps(_g)
_register_function_fakes()

# the autocast policy of the registered ops (torchlie/_autocast.py): forward and backward ops
_AUTOCAST_LIB = torch.library.Library("torchlie", "IMPL")
_autocast.register_op_kernels(_AUTOCAST_LIB, [f"torchlie::{g.key}_{op.name}{suffix}" for g in GROUPS.values()
                                              for op in OPS.values()
                                              for suffix in ("", "_backward") if suffix == "" or op.backward])

_GROUPS_BY_KEY = {g.key: g for g in GROUPS.values()}


@torch.library.impl("torchlie::reference_backward", "CompositeImplicitAutograd")
def _reference_backward(group, op, args, kind):
    """The differentiable backward of ``torchlie::<group>_<op>`` (the C++ Autograd kernels call
    this when a backward runs with grad mode on): the formulas of torchlie.reference, recorded by
    autograd. ``args`` are the backward op's tensor arguments, ``kind`` the jacobian kind."""
    g = _GROUPS_BY_KEY[group]
    validate_backward(g, OPS[op], tuple(args) + ((kind,) if op == "jacobian" else ()))
    if op == "jacobian":
        out = ref.jacobian_backward(g, *args, JACOBIAN_KINDS[kind])
    else:
        out = getattr(ref, op + "_backward")(g, *args)
    return list(out) if isinstance(out, tuple) else [out]

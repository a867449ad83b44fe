"""Testing helpers for code built on torchlie's groups (``import torchlie.testing``).

* :func:`gradcheck` / :func:`gradgradcheck`: torch.autograd.gradcheck / gradgradcheck for
  functions of group elements. A group-element argument is perturbed along the group through a
  float64 tangent delta (X = exp(delta) X0, or X0 exp(delta)), so the check compares the
  function's backward with finite differences that stay on the group; group-valued outputs can be
  compared in local coordinates. On failure the message names the argument and the worst entry.
* :func:`numerical_jacobian` / :func:`analytic_jacobian`: the Jacobian of a function of one
  (batch of) element(s) in tangent coordinates, by central differences or by autograd.
* :func:`hard_tangents` / :func:`hard_elements` / :func:`random`: a curated set of hard inputs
  (identity, tiny tangents, rotation angles near pi, large translations and scales, SL3/Aff2
  elements with eigenvalues near the negative real axis) and random batches mixing them in.
* :func:`assert_on_group` / :func:`assert_close_on_group`: assertions with messages that name
  the first failing batch index.

The perturbations and the hard elements use ``torch.linalg.matrix_exp`` of the generator
combination (the definition of exp), not torchlie's kernels, so a check of a torchlie op does
not depend on that op's own exp. Everything is plain PyTorch: any device (CPU tensors run the
C++ kernels inside the checked function, other devices torchlie.reference), any batch shape.
See docs/testing.md.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Tuple

import torch
from torch.autograd.gradcheck import GradcheckError

from . import _checking
from ._group import LieGroup

__all__ = ["gradcheck", "gradgradcheck", "numerical_jacobian", "analytic_jacobian", "hard_tangents",
           "hard_elements", "random", "assert_on_group", "assert_close_on_group"]

_SIDES = ("left", "right")
_LOG_TERMS = 8  # terms of the logarithm's series in the local coordinates of group-valued outputs


# ------------------------------------------------------------------------------------------
# the exponential and the local coordinates used by the checks (definitions, not the kernels)
# ------------------------------------------------------------------------------------------
_GENERATORS: Dict[tuple, torch.Tensor] = {}


def _generators(group: LieGroup, dtype, device) -> torch.Tensor:
    key = (group.name, dtype, str(device))
    G = _GENERATORS.get(key)
    if G is None:
        G = torch.tensor(group.info.generators, dtype=torch.float64).to(dtype=dtype, device=device)
        _GENERATORS[key] = G
    return G


def _hat(group: LieGroup, v: torch.Tensor) -> torch.Tensor:
    return torch.einsum("...k,kab->...ab", v, _generators(group, v.dtype, v.device))


def _vee(group: LieGroup, M: torch.Tensor) -> torch.Tensor:
    # least-squares coefficients in the (mutually orthogonal) generator basis
    G = _generators(group, M.dtype, M.device)
    return torch.einsum("...ab,kab->...k", M, G) / (G * G).sum((-1, -2))


def _expm(group: LieGroup, delta: torch.Tensor) -> torch.Tensor:
    return torch.linalg.matrix_exp(_hat(group, delta))


def _perturb(group: LieGroup, X: torch.Tensor, delta: torch.Tensor, side: str) -> torch.Tensor:
    E = _expm(group, delta)
    return E @ X if side == "left" else X @ E


def _log_near_identity(group: LieGroup, Z: torch.Tensor) -> torch.Tensor:
    """vee(log Z) for Z near the identity, by the series sum (-1)^(m+1) (Z - I)^m / m: exact to
    rounding for the perturbations of a gradient check, and differentiable to any order."""
    n = Z.shape[-1]
    E = Z - torch.eye(n, dtype=Z.dtype, device=Z.device)
    term, total = E, E
    for m in range(2, _LOG_TERMS + 1):
        term = term @ E
        total = total + ((-1) ** (m + 1) / m) * term
    return _vee(group, total)


def _check_side(side, where):
    if side not in _SIDES:
        raise ValueError(f"torchlie.testing.{where}: side must be 'left' or 'right', got {side!r}")


def _check_group(group, where, what="group"):
    if not isinstance(group, LieGroup):
        raise TypeError(f"torchlie.testing.{where}: {what} must be a torchlie group (torchlie.SE3, ...), "
                        f"got {type(group).__name__}")


def _shape(t):
    return tuple(t.shape)


def _check_element_shape(group, X, where, what):
    n = group.matrix_size
    if not isinstance(X, torch.Tensor):
        raise TypeError(f"torchlie.testing.{where}: {what} must be a tensor, got {type(X).__name__}")
    if X.dim() < 2 or X.shape[-2:] != (n, n):
        raise ValueError(f"torchlie.testing.{where}: {what} must be a {group.name} element of shape "
                         f"(..., {n}, {n}), got {_shape(X)}")


# ------------------------------------------------------------------------------------------
# gradcheck / gradgradcheck
# ------------------------------------------------------------------------------------------
class _Lifted:
    """fn with its group-element arguments replaced by tangent perturbations (delta = 0 at the
    point of the check) and its group-valued outputs by local coordinates around their value at
    that point."""

    def __init__(self, fn, inputs, groups, side, output_groups, where):
        _check_side(side, where)
        if isinstance(inputs, torch.Tensor):
            inputs = (inputs,)
        self.inputs = tuple(inputs)
        self.groups = dict(groups or {})
        self.output_groups = dict(output_groups or {})
        self.side = side
        self.fn = fn
        self.where = where
        for pos, G in self.groups.items():
            if not isinstance(pos, int) or not 0 <= pos < len(self.inputs):
                raise ValueError(f"torchlie.testing.{where}: groups names argument position {pos!r}, but fn "
                                 f"gets {len(self.inputs)} argument(s)")
            _check_group(G, where, f"groups[{pos}]")
            _check_element_shape(G, self.inputs[pos], where, f"input {pos}")
        for pos, G in self.output_groups.items():
            _check_group(G, where, f"output_groups[{pos}]")
        for i, x in enumerate(self.inputs):
            if not isinstance(x, torch.Tensor):
                continue
            checked = i in self.groups or x.requires_grad
            if checked and x.dtype != torch.float64:
                what = f"{self.groups[i].name} element" if i in self.groups else "a tensor that requires grad"
                raise ValueError(f"torchlie.testing.{where}: input {i} ({what}) is {x.dtype}; gradient checks "
                                 f"need float64 (finite differences in lower precision are dominated by "
                                 f"rounding): pass it as .double()")
        self.leaves = []
        self.base = {}
        for i, x in enumerate(self.inputs):
            if i in self.groups:
                G = self.groups[i]
                self.base[i] = x.detach()
                self.leaves.append(torch.zeros(x.shape[:-2] + (G.dof,), dtype=torch.float64, device=x.device,
                                               requires_grad=True))
            else:
                self.leaves.append(x)
        self.y0 = {}
        if self.output_groups:
            with torch.no_grad():
                raw, _ = self._raw(*[l.detach() if isinstance(l, torch.Tensor) else l for l in self.leaves])
            for j, G in self.output_groups.items():
                if not 0 <= j < len(raw):
                    raise ValueError(f"torchlie.testing.{where}: output_groups names output {j}, but fn returns "
                                     f"{len(raw)} output(s)")
                _check_element_shape(G, raw[j], where, f"output {j}")
                Y0 = raw[j].detach().to(torch.float64)
                self.y0[j] = torch.linalg.inv(Y0)

    def _raw(self, *args):
        real = []
        for i, a in enumerate(args):
            if i in self.groups:
                real.append(_perturb(self.groups[i], self.base[i], a, self.side))
            else:
                real.append(a)
        out = self.fn(*real)
        single = isinstance(out, torch.Tensor)
        return ((out,) if single else tuple(out)), single

    def __call__(self, *args):
        outs, single = self._raw(*args)
        if self.y0:
            outs = list(outs)
            for j, G in self.output_groups.items():
                Y, Y0i = outs[j], self.y0[j]
                Z = Y @ Y0i if self.side == "left" else Y0i @ Y
                outs[j] = _log_near_identity(G, Z)
            outs = tuple(outs)
        return outs[0] if single and len(outs) == 1 else outs

    # -------------------------------------------------------------- naming for messages
    def input_name(self, i):
        if i < len(self.inputs):
            if i in self.groups:
                G = self.groups[i]
                how = "exp(delta) X0" if self.side == "left" else "X0 exp(delta)"
                return f"input {i} ({G.name} element, perturbed along the group: X = {how})", "delta"
            return f"input {i}", f"input[{i}]"
        return f"grad_outputs[{i - len(self.inputs)}]", f"grad_outputs[{i - len(self.inputs)}]"

    def output_name(self, j, second_order):
        if second_order:
            return f"the first-order gradient with respect to {self.input_name(self._diff[j])[0]}"
        if j in self.output_groups:
            side = "log(Y Y0^-1)" if self.side == "left" else "log(Y0^-1 Y)"
            return f"output {j} ({self.output_groups[j].name} element, in local coordinates {side})"
        return f"output {j}"

    # -------------------------------------------------------------- second order
    def first_order(self, grad_outputs):
        """(function of leaves + grad_outputs returning the first-order gradients, its inputs):
        what torch.autograd.gradgradcheck differentiates."""
        n = len(self.leaves)
        self._diff = [i for i, x in enumerate(self.leaves) if isinstance(x, torch.Tensor) and x.requires_grad]

        def grads(*args):
            ins, gos = args[:n], args[n:]
            outs = self(*ins)
            outs = [o for o in ((outs,) if isinstance(outs, torch.Tensor) else outs) if o.requires_grad]
            gs = torch.autograd.grad(outs, [ins[i] for i in self._diff], list(gos), create_graph=True,
                                     allow_unused=True)
            return tuple(torch.zeros_like(ins[i]) if g is None else g for i, g in zip(self._diff, gs))

        return grads, tuple(self.leaves) + tuple(grad_outputs)


def _index(shape, flat):
    idx = []
    for s in reversed(shape):
        idx.append(flat % s)
        flat //= s
    return tuple(reversed(idx)) if shape else ()


def _fmt_index(t):
    return "[" + ", ".join(str(int(i)) for i in t) + "]"


def _jacobians(f, inputs, eps):
    """{(output j, input i): (analytic, numerical)} for every differentiable input, each (numel out,
    numel in): autograd rows and central differences."""
    diff = [i for i, x in enumerate(inputs) if isinstance(x, torch.Tensor) and x.requires_grad]
    with torch.enable_grad():
        outs = f(*inputs)
    outs = (outs,) if isinstance(outs, torch.Tensor) else tuple(outs)
    result = {}
    for j, out in enumerate(outs):
        flat = out.reshape(-1)
        rows = {i: [] for i in diff}
        for r in range(flat.numel()):
            if flat.requires_grad:
                gs = torch.autograd.grad(flat[r], [inputs[i] for i in diff], retain_graph=True, allow_unused=True)
            else:
                gs = [None] * len(diff)
            for i, g in zip(diff, gs):
                rows[i].append(torch.zeros_like(inputs[i]).reshape(-1) if g is None else g.detach().reshape(-1))
        for i in diff:
            x = inputs[i]
            ana = torch.stack(rows[i]) if rows[i] else x.new_zeros(0, x.numel())
            num = x.new_zeros(flat.numel(), x.numel())
            base = x.detach()
            for c in range(x.numel()):
                cols = []
                for sign in (1.0, -1.0):
                    xp = base.clone()
                    xp.view(-1)[c] += sign * eps
                    args = list(inputs)
                    args[i] = xp.requires_grad_(True)  # (a first-order gradient function differentiates it)
                    with torch.enable_grad():
                        o = f(*args)
                    o = (o,) if isinstance(o, torch.Tensor) else tuple(o)
                    cols.append(o[j].detach().reshape(-1))
                num[:, c] = (cols[0] - cols[1]) / (2 * eps)
            result[(j, i)] = (ana, num, tuple(out.shape), tuple(x.shape))
    return result


def _diagnose(f, inputs, lifted, eps, atol, rtol, second_order):
    """The worst entry over all (output, input) pairs, by |analytic - numerical| relative to the
    allowed atol + rtol |numerical|; None when every entry is within it."""
    worst = None
    for (j, i), (ana, num, oshape, ishape) in _jacobians(f, inputs, eps).items():
        if ana.numel() == 0:
            continue
        excess = (ana - num).abs() / (atol + rtol * num.abs())
        excess = torch.nan_to_num(excess, nan=math.inf)
        r, c = divmod(int(excess.argmax()), excess.shape[1])
        score = float(excess[r, c])
        if worst is None or score > worst[0]:
            worst = (score, j, i, r, c, float(ana[r, c]), float(num[r, c]), oshape, ishape)
    if worst is None or worst[0] <= 1.0:
        return None
    score, j, i, r, c, a, n, oshape, ishape = worst
    iname, var = lifted.input_name(i)
    oname = lifted.output_name(j, second_order)
    return (f"the gradient of {oname} with respect to {iname} is wrong: worst entry "
            f"d out{_fmt_index(_index(oshape, r))} / d {var}{_fmt_index(_index(ishape, c))}: analytic {a:.6g}, "
            f"numerical {n:.6g} (|difference| {abs(a - n):.3g} > atol {atol:g} + rtol {rtol:g} * |numerical|)")


def _run(check, where, fn, inputs, groups, side, output_groups, kw, second_order, grad_outputs=None):
    lifted = _Lifted(fn, inputs, groups, side, output_groups, where)
    raise_exception = kw.pop("raise_exception", True)
    eps, atol, rtol = kw.get("eps", 1e-6), kw.get("atol", 1e-5), kw.get("rtol", 1e-3)
    if second_order:
        if grad_outputs is None:
            # like torch.autograd.gradgradcheck's: uniform in [-1, 1], one per differentiable output,
            # from a fixed seed (the same check every run)
            with torch.enable_grad():
                outs = lifted(*lifted.leaves)
            outs = [o for o in ((outs,) if isinstance(outs, torch.Tensor) else outs) if o.requires_grad]
            gen = torch.Generator(device="cpu").manual_seed(0)
            grad_outputs = tuple((2 * torch.rand(o.shape, generator=gen, dtype=torch.float64) - 1).to(o)
                                 .requires_grad_() for o in outs)
        elif isinstance(grad_outputs, torch.Tensor):
            grad_outputs = (grad_outputs,)
        args = (lifted, tuple(lifted.leaves), tuple(grad_outputs))
    else:
        args = (lifted, tuple(lifted.leaves))
    try:
        return check(*args, raise_exception=True, **kw)
    except GradcheckError as err:
        if not raise_exception:
            return False
        if second_order:
            f, f_inputs = lifted.first_order(grad_outputs)
        else:
            f, f_inputs = lifted, tuple(lifted.leaves)
        detail = _diagnose(f, f_inputs, lifted, eps, atol, rtol, second_order)
        if detail is None:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            detail = f"torch.autograd.{check.__name__} failed: {first}"
        raise GradcheckError(f"torchlie.testing.{where}: {detail}") from err


def gradcheck(fn: Callable, inputs, groups: Optional[Dict[int, LieGroup]] = None, side: str = "left",
              output_groups: Optional[Dict[int, LieGroup]] = None, **kw) -> bool:
    """torch.autograd.gradcheck of ``fn(*inputs)`` with its group-element arguments perturbed
    along the group.

    groups: {argument position: group}. Each such argument X0 (..., n, n) is replaced by
    X = exp(delta) X0 (side="left") or X0 exp(delta) (side="right"), delta a float64 zero
    tangent (..., k) that requires grad, exp the matrix exponential of the generator combination.
    Other tensors are checked as usual (those that require grad).
    output_groups: {output index: group}. Such an output Y (..., n, n) is compared through local
    coordinates around its value Y0 at delta = 0: log(Y Y0^-1) (left) or log(Y0^-1 Y) (right).
    kw: the options of torch.autograd.gradcheck (eps, atol, rtol, raise_exception, fast_mode, ...).

    Returns True, or raises torch.autograd.gradcheck.GradcheckError naming the argument and the
    worst entry (analytic vs numerical); with raise_exception=False returns False instead.
    A float32 (or other non-float64) argument that is checked raises ValueError.
    """
    return _run(torch.autograd.gradcheck, "gradcheck", fn, inputs, groups, side, output_groups, dict(kw), False)


def gradgradcheck(fn: Callable, inputs, groups: Optional[Dict[int, LieGroup]] = None, side: str = "left",
                  output_groups: Optional[Dict[int, LieGroup]] = None, grad_outputs=None, **kw) -> bool:
    """torch.autograd.gradgradcheck with the perturbations of :func:`gradcheck`: the second
    derivatives along the group. grad_outputs (one per output that requires grad, of the shapes
    of the outputs as checked: local coordinates for output_groups) default to uniform [-1, 1]
    tensors from a fixed seed, like torch's random ones but the same every run; kw as for
    torch.autograd.gradgradcheck."""
    return _run(torch.autograd.gradgradcheck, "gradgradcheck", fn, inputs, groups, side, output_groups, dict(kw),
                True, grad_outputs)


# ------------------------------------------------------------------------------------------
# Jacobians in tangent coordinates
# ------------------------------------------------------------------------------------------
def _jacobian_setup(fn, X, group, side, where):
    _check_group(group, where)
    _check_side(side, where)
    _check_element_shape(group, X, where, "X")
    batch = tuple(X.shape[:-2])
    with torch.no_grad():
        out = fn(X.detach())
    if not isinstance(out, torch.Tensor):
        raise TypeError(f"torchlie.testing.{where}: fn must return one tensor, got {type(out).__name__}")
    if tuple(out.shape[: len(batch)]) != batch:
        raise ValueError(f"torchlie.testing.{where}: fn must act on each element of the batch: its output "
                         f"{_shape(out)} does not start with the batch shape {batch} of X {_shape(X)}")
    m = int(math.prod(out.shape[len(batch):]))
    return batch, m


def numerical_jacobian(fn: Callable[[torch.Tensor], torch.Tensor], X: torch.Tensor, group: LieGroup,
                       side: str = "left", eps: float = 1e-6) -> torch.Tensor:
    """Central differences of fn in tangent coordinates at X: J[..., i, j] = d fn(X')[..., i] /
    d delta_j at delta = 0, X' = exp(delta) X (left) or X exp(delta) (right).

    X (..., n, n); fn maps a batch of elements to a tensor whose leading dimensions are the batch
    (each element's output its own: delta perturbs every element at once). Returns
    (..., out_numel, k) in X's dtype (use float64: eps is an absolute step)."""
    batch, m = _jacobian_setup(fn, X, group, side, "numerical_jacobian")
    k = group.dof
    X = X.detach()
    J = X.new_zeros(batch + (m, k))
    with torch.no_grad():
        for j in range(k):
            d = X.new_zeros(batch + (k,))
            d[..., j] = eps
            fp = fn(_perturb(group, X, d, side)).reshape(batch + (m,))
            fm = fn(_perturb(group, X, -d, side)).reshape(batch + (m,))
            J[..., j] = (fp - fm) / (2 * eps)
    return J


def analytic_jacobian(fn: Callable[[torch.Tensor], torch.Tensor], X: torch.Tensor, group: LieGroup,
                      side: str = "left") -> torch.Tensor:
    """The Jacobian of :func:`numerical_jacobian` by autograd (fn's backward) through the tangent
    perturbation: (..., out_numel, k)."""
    batch, m = _jacobian_setup(fn, X, group, side, "analytic_jacobian")
    k = group.dof
    d = X.new_zeros(batch + (k,)).requires_grad_(True)
    with torch.enable_grad():
        out = fn(_perturb(group, X.detach(), d, side)).reshape(batch + (m,))
        rows = []
        for i in range(m):
            if out.requires_grad:
                (g,) = torch.autograd.grad(out[..., i].sum(), d, retain_graph=True, allow_unused=True)
            else:
                g = None
            rows.append(torch.zeros_like(d) if g is None else g)
    return torch.stack(rows, -2).detach() if rows else X.new_zeros(batch + (0, k))


# ------------------------------------------------------------------------------------------
# curated hard inputs
# ------------------------------------------------------------------------------------------
def _generator_indices(group: LieGroup):
    """(rotation, translation, log-scale, planar rotation) coordinates of the tangent, read from
    the generator table: rotation = the skew generators of the rotation block, translation = the
    generators E_{i, n-1} of a group with a structural last row, log-scale = -E_{n-1, n-1}, planar
    rotation = [[0, -1], [1, 0]] in the top-left block (also for Aff2 and SL3)."""
    info = group.info
    G = torch.tensor(info.generators, dtype=torch.float64)
    n, r = info.matrix_size, info.rotation_block
    rot, trans, scale, planar = [], [], [], []
    for i, g in enumerate(G):
        nz = g != 0
        if r and not nz[r:, :].any() and not nz[:, r:].any() and torch.equal(g[:r, :r], -g[:r, :r].T):
            rot.append(i)
        if info.last_row != "none" and nz.sum() == 1 and nz[: n - 1, n - 1].any() and g[: n - 1, n - 1].sum() == 1:
            trans.append(i)
        if info.last_row == "scale" and nz.sum() == 1 and float(g[n - 1, n - 1]) == -1.0:
            scale.append(i)
        R2 = torch.zeros(n, n, dtype=torch.float64)
        R2[0, 1], R2[1, 0] = -1.0, 1.0
        if torch.equal(g, R2):
            planar.append(i)
    return rot, trans, scale, planar


def _unit(k):
    u = torch.sin(1.7 * torch.arange(k, dtype=torch.float64) + 0.5)
    return u / u.norm()


_AXIS = torch.tensor([2.0, -3.0, 6.0], dtype=torch.float64) / 7.0  # a unit rotation axis
_TRANSLATION = torch.tensor([0.4, -0.3, 0.2], dtype=torch.float64)


def hard_tangents(group: LieGroup, dtype=torch.float64, device=None) -> Tuple[List[str], torch.Tensor]:
    """(labels, tangents (m, k)): the curated hard cases of ``group``.

    Every group: the identity and tangents of norm 1e-12, 1e-8, 1e-5. Groups with a rotation
    (SO2, SE2, Sim2, SO3, SE3, Sim3): rotation angle pi - 1e-9, pi - 1e-4 and 2.5 (the other
    coordinates moderate). Groups with a translation (SE2, Sim2, Aff2, SE3, Sim3): translation of
    norm 1e3. Sim2 / Sim3: log-scale lambda = +3 and -3. SL3 and Aff2: the rotation generator's
    coefficient pi - 1e-4 with a small dilation (a complex eigenvalue pair next to the negative
    real axis: a real principal logarithm still exists)."""
    _check_group(group, "hard_tangents")
    k = group.dof
    rot, trans, scale, planar = _generator_indices(group)
    zero = torch.zeros(k, dtype=torch.float64)
    u = _unit(k)
    out = [("identity", zero.clone()), ("tangent1e-12", 1e-12 * u), ("tangent1e-8", 1e-8 * u),
           ("tangent1e-5", 1e-5 * u)]

    def moderate(angle=None):
        v = zero.clone()
        if trans:
            v[trans] = _TRANSLATION[: len(trans)]
        if scale:
            v[scale] = 0.25
        if rot:
            v[rot] = (angle if angle is not None else 0.3) * (_AXIS if len(rot) == 3 else torch.ones(1, dtype=torch.float64))
        return v

    if rot:
        for label, angle in (("angle_pi-1e-9", math.pi - 1e-9), ("angle_pi-1e-4", math.pi - 1e-4),
                             ("angle2.5", 2.5)):
            out.append((label, moderate(angle)))
    if trans:
        v = moderate() if rot or scale else 0.1 * u
        t = torch.tensor([1.0, -2.0, 2.0][: len(trans)], dtype=torch.float64)
        v[trans] = 1e3 * t / t.norm()
        out.append(("translation1e3", v))
    if scale:
        for lam in (3.0, -3.0):
            v = moderate()
            v[scale] = lam
            out.append((f"lambda{lam:+g}", v))
    if not rot and planar:  # SL3, Aff2
        i = planar[0]
        v = zero.clone()
        v[i], v[i + 1] = math.pi - 1e-4, 0.05  # the next generator: the dilation of Aff2 / SL3
        out.append(("near_negative_eigenvalues", v))
        v = zero.clone()
        v[trans or [0, 1]] = torch.tensor([0.3, -0.2], dtype=torch.float64)
        v[i], v[i + 1] = math.pi - 1e-4, -0.05
        out.append(("near_negative_eigenvalues_translated", v))
    labels = [label for label, _ in out]
    return labels, torch.stack([v for _, v in out]).to(dtype=dtype, device=device)


def hard_elements(group: LieGroup, dtype=torch.float64, device=None) -> Tuple[List[str], torch.Tensor]:
    """(labels, elements (m, n, n)): torch.linalg.matrix_exp of the generator combinations of
    :func:`hard_tangents`, computed in float64 on the CPU, then cast to dtype and moved to device."""
    labels, V = hard_tangents(group)
    return labels, _expm(group, V).to(dtype=dtype, device=device)


def random(group: LieGroup, n: int, generator: Optional[torch.Generator] = None, dtype=torch.float64,
           device=None) -> torch.Tensor:
    """n elements (n, N, N) mixing hard elements (up to half of them, drawn from
    :func:`hard_elements`) with random ones (matrix_exp of 0.5 * randn tangents), in an order
    drawn from ``generator``."""
    _check_group(group, "random")
    _, H = hard_elements(group)
    h = min(H.shape[0], (n + 1) // 2)
    pick = torch.randperm(H.shape[0], generator=generator)[:h]
    v = 0.5 * torch.randn(n - h, group.dof, generator=generator, dtype=torch.float64)
    X = torch.cat([H[pick], _expm(group, v)])
    X = X[torch.randperm(n, generator=generator)]
    return X.to(dtype=dtype, device=device)


# ------------------------------------------------------------------------------------------
# assertions
# ------------------------------------------------------------------------------------------
_ON_GROUP_ATOL = {torch.float64: 1e-8, torch.float32: 1e-4, torch.float16: 1e-2, torch.bfloat16: 6e-2}
_CLOSE_TOL = {torch.float64: (1e-7, 1e-7), torch.float32: (1.3e-6, 1e-5), torch.float16: (1e-3, 1e-5),
              torch.bfloat16: (1.6e-2, 1e-5)}  # (rtol, atol): torch.testing.assert_close's defaults


def _batch_index(mask):
    return tuple(int(i) for i in torch.nonzero(mask)[0]) if mask.dim() else ()


def _fmt_element(x):
    return "[" + ", ".join("[" + ", ".join(f"{float(e):.6g}" for e in row) + "]" for row in x) + "]"


def assert_on_group(X: torch.Tensor, group: LieGroup, atol: Optional[float] = None) -> None:
    """Raise AssertionError unless every element of X (..., n, n) is on ``group`` within atol, by
    the criteria of ``group.is_valid`` (orthogonality and det +1 of the rotation block, det 1 for
    SL3, det > 0 of Aff2's linear block, the structural last row, finite entries). atol defaults to
    1e-8 (float64), 1e-4 (float32), 1e-2 (float16), 6e-2 (bfloat16). The message names the first
    bad batch index (row-major), what is wrong with it, and its entries."""
    _check_group(group, "assert_on_group")
    n = group.matrix_size
    if not isinstance(X, torch.Tensor) or X.dim() < 2 or X.shape[-2:] != (n, n):
        got = _shape(X) if isinstance(X, torch.Tensor) else type(X).__name__
        raise AssertionError(f"not a {group.name} element: expected shape (..., {n}, {n}), got {got}")
    if not X.is_floating_point():
        raise AssertionError(f"not a {group.name} element: dtype {X.dtype} is not floating point")
    if atol is None:
        atol = _ON_GROUP_ATOL.get(X.dtype, 1e-8)
    ok, reasons = _checking.validity(group.info, X, atol)
    if bool(ok.all()):
        return
    first = _batch_index(~ok)
    whats = [what for what, bad in reasons if bool(bad[first])]
    count = int((~ok).sum())
    raise AssertionError(f"{count} of {ok.numel()} element(s) are not on {group.name} (atol {atol:g}); the first at "
                         f"batch index {first}: it has {' and '.join(whats)}; X{list(first)} = "
                         f"{_fmt_element(X.detach()[first].cpu())}")


def assert_close_on_group(X: torch.Tensor, Y: torch.Tensor, group: LieGroup, atol: Optional[float] = None,
                          rtol: Optional[float] = None) -> None:
    """Raise AssertionError unless X and Y (broadcasting batch shapes) are close on ``group``:
    the distance ||log(X^-1 Y)|| (2-norm of the tangent, computed in float64 with
    torch.linalg.solve and group.log) is at most atol + rtol * max|Y| for every element. atol and
    rtol default to torch.testing.assert_close's for the lower of the two dtypes. A distance that
    is not finite (no real logarithm, non-finite entries) fails. The message names the first
    failing batch index, its distance and the largest distance."""
    _check_group(group, "assert_close_on_group")
    n = group.matrix_size
    for what, T in (("X", X), ("Y", Y)):
        if not isinstance(T, torch.Tensor) or T.dim() < 2 or T.shape[-2:] != (n, n):
            got = _shape(T) if isinstance(T, torch.Tensor) else type(T).__name__
            raise AssertionError(f"{what} is not a {group.name} element: expected shape (..., {n}, {n}), got {got}")
    try:
        batch = torch.broadcast_shapes(X.shape[:-2], Y.shape[:-2])
    except RuntimeError:
        raise AssertionError(f"the batch shapes of X {_shape(X)} and Y {_shape(Y)} do not broadcast") from None
    low = X.dtype if torch.finfo(X.dtype).eps >= torch.finfo(Y.dtype).eps else Y.dtype
    d_rtol, d_atol = _CLOSE_TOL.get(low, _CLOSE_TOL[torch.float64])
    rtol = d_rtol if rtol is None else rtol
    atol = d_atol if atol is None else atol
    Xd = X.detach().to(torch.float64).expand(batch + (n, n))
    Yd = Y.detach().to(torch.float64).expand(batch + (n, n))
    with _checking.checking(False):
        D = torch.linalg.solve(Xd, Yd)
        dist = group.log(D).norm(dim=-1)
    scale = Yd.abs().amax((-2, -1))
    tol = atol + rtol * scale
    bad = ~(dist <= tol)
    if not bool(bad.any()):
        return
    first = _batch_index(bad)
    worst_d = torch.nan_to_num(dist, nan=math.inf)
    worst = _batch_index(worst_d == worst_d.max())
    dfirst = float(dist[first])
    why = " (no finite logarithm of X^-1 Y)" if not math.isfinite(dfirst) else ""
    raise AssertionError(f"X and Y are not close on {group.name}: {int(bad.sum())} of {bad.numel()} element(s) "
                         f"differ; the first at batch index {first}: distance ||log(X^-1 Y)|| = {dfirst:.3g}{why} > "
                         f"atol {atol:g} + rtol {rtol:g} * max|Y| ({float(scale[first]):.3g}); the largest distance "
                         f"{float(dist[worst]):.3g} at batch index {worst}")

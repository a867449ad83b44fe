"""The op table of the Python side: every op registered for every group (torchlie::<key>_<op>,
and torchlie::<key>_<op>_backward for a differentiable one), with its arguments, its output and
what its backward takes. It is csrc/library/ops.def for Python (a test checks that the two agree)
and drives the fake kernels and the autograd.Functions of the reference path (torchlie/_ops.py),
the routing of the namespace objects (torchlie/_group.py) and the tests' argument table.

Argument kinds: ``element`` (..., n, n) group element; ``tangent`` (..., k); ``point`` (..., d)
Euclidean or (..., n) homogeneous; ``jacobian_kind`` an int (JACOBIAN_KINDS); ``points`` /
``weights`` (..., P, d) / (..., P) of the normal equations; ``image_points`` (..., P, d - 1) and
``intrinsics`` (..., d, d) of the projected normal equations.

Output kinds (shapes after the broadcast batch): ``element`` (n, n), ``tangent`` (k,),
``point`` (pd,), ``point_jacobian`` (pd, k), ``tangent_matrix`` (k, k), ``normal_equations``
((k, k), (k,), ()), ``projected_normal_equations`` ((k, k), (k,), (), () int64: the points in
front of the camera).

Backward kinds (csrc/library/autograd.cpp's Function kinds): ``saves_output`` backward(input,
output, grad) -> grad of input; ``inv`` backward(output, grad); ``unary`` backward(input, grad);
``binary`` backward(X, b, grad) -> (gX, gb); ``jacobian`` backward(v, grad, kind); None: no C++
Autograd kernel. ``fused_backward``: a fused op (TORCHLIE_FUSED_OP) with a first-order backward op
torchlie::<key>_<op>_backward(inputs..., gradients of the differentiable outputs) -> gradients of
the inputs, which the Python wrapper's autograd.Function calls.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

JACOBIAN_KINDS = ("jl", "jr", "jl_inv", "jr_inv")


@dataclass(frozen=True)
class Op:
    name: str
    args: Tuple[str, ...]
    out: str
    backward: Optional[str]
    fused_backward: bool = False

    @property
    def elements(self) -> Tuple[int, ...]:
        """Positions of the group-element arguments (validated in check mode)."""
        return tuple(i for i, a in enumerate(self.args) if a == "element")


OPS = {op.name: op for op in (
    Op("exp", ("tangent",), "element", "saves_output"),
    Op("log", ("element",), "tangent", "saves_output"),
    Op("inv", ("element",), "element", "inv"),
    Op("compose", ("element", "element"), "element", "binary"),
    Op("act", ("element", "point"), "point", "binary"),
    Op("act_jacobian", ("element", "point"), "point_jacobian", "binary"),
    Op("adjoint", ("element",), "tangent_matrix", "unary"),
    Op("adjoint_apply", ("element", "tangent"), "tangent", "binary"),
    Op("adjoint_transpose_apply", ("element", "tangent"), "tangent", "binary"),
    Op("jacobian", ("tangent", "jacobian_kind"), "tangent_matrix", "jacobian"),
    Op("act_normal_equations", ("element", "points", "points", "weights"), "normal_equations", None,
       fused_backward=True),
    Op("project_normal_equations", ("element", "points", "image_points", "intrinsics", "weights"),
       "projected_normal_equations", None, fused_backward=True),
)}

DIFFERENTIABLE = tuple(name for name, op in OPS.items() if op.backward is not None)

# The functions that belong to no group (csrc/library/functions.def), torchlie::<name>: float32 /
# float64, forward only but for solve_spd's first-order backward (solve_spd_backward); their
# arguments' kinds: ``points`` (..., P, d), ``planar_points`` (..., P, 2), ``weights`` (..., P),
# ``spd_matrix`` (..., k, k), ``vector`` (..., k).
FUNCTIONS = {
    "hartley_normalize": ("points",),
    "homography_dlt": ("planar_points", "planar_points", "weights"),
    "solve_spd": ("spd_matrix", "vector", "vector"),
    "solve_spd_backward": ("spd_matrix", "vector", "vector", "vector"),
}

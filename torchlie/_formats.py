"""Conversions to and from other parameterisations (quaternions, (R, t), lietorch / PyPose
vectors, (x, y, theta), complex numbers, the [sR t; 0 1] similarity convention) and the derived
operations between, local, plus and tangent_grad of every group.

Everything is pure torch (differentiable, any leading batch shape, broadcasting the batch
dimensions of multi-argument functions). docs/formats.md documents every function.
"""
from __future__ import annotations

import math
import types

import torch

from . import _autocast
from . import _estimation
from ._groups import GroupInfo

_ORDERS = ("xyzw", "wxyz")


# ---------------------------------------------------------------------------------- checks
from ._ops import _shape, broadcast_shapes  # _shape: "(3,)", "(2, 4)"


def _check_float(g: GroupInfo, op, t, what, allow_complex=False):
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{g.name}.{op}: expected {what} as a torch.Tensor, got {type(t).__name__}")
    if not (t.is_floating_point() or (allow_complex and t.is_complex())):
        raise TypeError(f"{g.name}.{op}: expected a floating-point {what}, got {t.dtype}")


def _check_vec(g: GroupInfo, op, t, size, what):
    _check_float(g, op, t, what)
    if t.dim() < 1 or t.shape[-1] != size:
        raise ValueError(f"{g.name}.{op}: expected {what} of shape (..., {size}), got {_shape(t)}")


def _check_mat(g: GroupInfo, op, t, rows, cols, what):
    _check_float(g, op, t, what)
    if t.dim() < 2 or t.shape[-2] != rows or t.shape[-1] != cols:
        raise ValueError(f"{g.name}.{op}: expected {what} of shape (..., {rows}, {cols}), got {_shape(t)}")


def _check_same(g: GroupInfo, op, *ts):
    dt = {t.dtype for t in ts}
    if len(dt) > 1:
        raise TypeError(f"{g.name}.{op}: arguments must have the same dtype, got "
                        + " and ".join(str(t.dtype) for t in ts))
    dev = {t.device for t in ts}
    if len(dev) > 1:
        raise ValueError(f"{g.name}.{op}: arguments must be on the same device, got "
                         + " and ".join(str(t.device) for t in ts))


def _batch(g: GroupInfo, op, *pairs):
    """Broadcast batch shape of (tensor, number of trailing non-batch dims) pairs."""
    shapes = [t.shape[: t.dim() - k] for t, k in pairs]
    try:
        return broadcast_shapes(*shapes)
    except RuntimeError:
        raise ValueError(f"{g.name}.{op}: batch shapes do not broadcast: "
                         + " and ".join(_shape(t) for t, _ in pairs)) from None


def _check_order(g, op, order):
    if order not in _ORDERS:
        raise ValueError(f"{g.name}.{op}: order must be 'xyzw' or 'wxyz', got {order!r}")


def _check_side(g, op, side):
    if side not in ("left", "right"):
        raise ValueError(f"{g.name}.{op}: side must be 'left' or 'right', got {side!r}")


# ---------------------------------------------------------------------------------- SO3 / quaternions
def _quat_to_matrix(q):
    """Unit quaternion (..., 4) in (x, y, z, w) order -> (..., 3, 3), after normalisation."""
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = (
        torch.stack((1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)), -1),
        torch.stack((2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)), -1),
        torch.stack((2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)), -1),
    )
    return torch.stack(rows, -2)


def _matrix_to_quat(R):
    """(..., 3, 3) rotation -> (x, y, z, w), w >= 0 (Shepperd's method).

    The four candidates 4w^2 = 1 + tr, 4x^2 = 1 + R00 - R11 - R22, ... sum to 4, so the
    largest is >= 1: its square root and the divisions by it are well-conditioned at every
    angle, and the gradient is finite everywhere (the branches not taken are evaluated on a
    clamped, finite value and receive zero gradient)."""
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    cand = torch.stack((1 + r00 + r11 + r22, 1 + r00 - r11 - r22,
                        1 - r00 + r11 - r22, 1 - r00 - r11 + r22), -1)
    best = cand.argmax(-1)
    # every branch on a value >= 0.5, so none produces inf / NaN (forward or backward)
    s = 2 * torch.sqrt(cand.clamp_min(0.5))            # s = 4 * (the large component)
    sw, sx, sy, sz = s.unbind(-1)
    qw = torch.stack(((r21 - r12) / sw, (r02 - r20) / sw, (r10 - r01) / sw, sw / 4), -1)
    qx = torch.stack((sx / 4, (r01 + r10) / sx, (r02 + r20) / sx, (r21 - r12) / sx), -1)
    qy = torch.stack(((r01 + r10) / sy, sy / 4, (r12 + r21) / sy, (r02 - r20) / sy), -1)
    qz = torch.stack(((r02 + r20) / sz, (r12 + r21) / sz, sz / 4, (r10 - r01) / sz), -1)
    allq = torch.stack((qw, qx, qy, qz), -2)            # (..., 4 branches, 4 xyzw)
    idx = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(allq, -2, idx).squeeze(-2)
    sign = torch.where(q[..., 3:] < 0, -1.0, 1.0).to(q.dtype)
    return q * sign


def _reorder_in(q, order):
    return q if order == "xyzw" else torch.cat((q[..., 1:], q[..., :1]), -1)


def _reorder_out(q, order):
    return q if order == "xyzw" else torch.cat((q[..., 3:], q[..., :3]), -1)


def from_quaternion(G, q, order="xyzw"):
    """Rotation matrix (..., 3, 3) of the quaternion q (..., 4), normalised first.

    order: "xyzw" (scipy, lietorch, PyPose, Eigen's coeffs()) or "wxyz" (Theseus, kornia,
    PyTorch3D). The result depends only on q / |q|, so the gradient with respect to q is
    orthogonal to q and scales as 1 / |q|; q = 0 gives NaN."""
    g = G.info
    _check_order(g, "from_quaternion", order)
    _check_vec(g, "from_quaternion", q, 4, "quaternion")
    return _quat_to_matrix(_reorder_in(q, order))


def to_quaternion(G, R, order="xyzw"):
    """Unit quaternion (..., 4) of the rotation R (..., 3, 3), canonical sign w >= 0.

    Shepperd's branch on the largest of trace and diagonal: accurate at every angle, finite
    gradient everywhere, including at angle pi (where w = 0 and either sign is canonical; the
    branch's largest component is returned positive)."""
    g = G.info
    _check_order(g, "to_quaternion", order)
    _check_mat(g, "to_quaternion", R, 3, 3, "rotation matrix")
    return _reorder_out(_matrix_to_quat(R), order)


def _check_seq(g, op, seq):
    if (not isinstance(seq, str) or len(seq) != 3 or not (seq.isupper() or seq.islower())
            or any(c not in "xyzXYZ" for c in seq) or seq[0].lower() == seq[1].lower()
            or seq[1].lower() == seq[2].lower()):
        raise ValueError(f"{g.name}.{op}: seq must be three axes from 'xyz' (extrinsic) or 'XYZ' "
                         f"(intrinsic), no axis twice in a row, got {seq!r}")


def _elementary(axis, angle):
    c, s = angle.cos(), angle.sin()
    o, z = torch.ones_like(c), torch.zeros_like(c)
    rows = {0: ((o, z, z), (z, c, -s), (z, s, c)),
            1: ((c, z, s), (z, o, z), (-s, z, c)),
            2: ((c, -s, z), (s, c, z), (z, z, o))}[axis]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def from_euler(G, angles, seq):
    """Rotation (..., 3, 3) of Euler angles (..., 3) in radians, with scipy's sequence
    semantics: upper case intrinsic (rotations about the moving axes, R = R_a1 R_a2 R_a3), lower
    case extrinsic (about the fixed axes, R = R_a3 R_a2 R_a1)."""
    g = G.info
    _check_seq(g, "from_euler", seq)
    _check_vec(g, "from_euler", angles, 3, "angles")
    axes = ["xyz".index(c.lower()) for c in seq]
    Rs = [_elementary(a, angles[..., i]) for i, a in enumerate(axes)]
    return Rs[0] @ Rs[1] @ Rs[2] if seq.isupper() else Rs[2] @ Rs[1] @ Rs[0]


def to_euler(G, R, seq):
    """Euler angles (..., 3) of the rotation R in scipy's conventions (see from_euler): the first
    and third in (-pi, pi], the second in [0, pi] for proper Euler sequences (first axis = third)
    and [-pi/2, pi/2] for Tait-Bryan ones. At gimbal lock (second angle 0 or pi, resp. +-pi/2) the
    first and third are not determined separately: the third is set to 0 (as scipy does) and the
    first carries the whole rotation about that axis. From the quaternion (Bernardes and Viollet's
    method, as scipy's)."""
    g = G.info
    _check_seq(g, "to_euler", seq)
    _check_mat(g, "to_euler", R, 3, 3, "rotation matrix")
    extrinsic = seq.islower()
    axes = ["xyz".index(c.lower()) for c in seq]
    if not extrinsic:  # an intrinsic sequence is the reversed extrinsic one
        axes = axes[::-1]
    i, j, k = axes
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = float((i - j) * (j - k) * (k - i) // 2)
    q = _matrix_to_quat(R)  # (x, y, z, w)
    qi, qj, qk, qw = q[..., i], q[..., j], q[..., k], q[..., 3]
    if symmetric:
        a, b, c, d = qw, qi, qj, qk * sign
    else:
        a, b, c, d = qw - qj, qi + qk * sign, qj + qw, qk * sign - qi
    second = 2 * torch.atan2(torch.hypot(c, d), torch.hypot(a, b))
    half_sum = torch.atan2(b, a)     # (first + third) / 2 of the extrinsic form
    half_diff = torch.atan2(-d, c)   # (first - third) / 2
    eps = 1e-7 if R.dtype == torch.float64 else 1e-3
    lock0 = second.abs() <= eps
    lockpi = (second - math.pi).abs() <= eps
    locked = lock0 | lockpi
    # at gimbal lock the angle that scipy sets to 0 is the third of the sequence as given: for an
    # intrinsic one that is the first of the reversed (extrinsic) form
    locked_angle = torch.where(lock0, 2 * half_sum, (2.0 if extrinsic else -2.0) * half_diff)
    zero = torch.zeros_like(second)
    first = torch.where(locked, locked_angle if extrinsic else zero, half_sum + half_diff)
    third = torch.where(locked, zero if extrinsic else locked_angle, half_sum - half_diff)
    first, third = _wrap(first), _wrap(third)
    if not symmetric:
        third = third * sign
        second = second - math.pi / 2
    if not extrinsic:
        first, third = third, first
    return torch.stack((first, second, third), -1)


def _wrap(x):
    """Angles to (-pi, pi]."""
    y = torch.remainder(x + math.pi, 2 * math.pi) - math.pi
    return torch.where(y == -math.pi, torch.full_like(y, math.pi), y)


# ---------------------------------------------------------------------------------- SE3 / Sim3
def _rt_matrix(R, t, corner):
    batch = broadcast_shapes(R.shape[:-2], t.shape[:-1], corner.shape)
    r = R.shape[-1]
    R = R.expand(batch + (r, r))
    t = t.expand(batch + (r,))
    top = torch.cat((R, t[..., :, None]), -1)
    bottom = torch.cat((torch.zeros(batch + (1, r), dtype=R.dtype, device=R.device),
                        corner.expand(batch)[..., None, None]), -1)
    return torch.cat((top, bottom), -2)


def from_rt(G, R, t):
    """[R t; 0 1] (..., n, n) from a rotation (..., r, r) and a translation (..., r); the
    batch dimensions broadcast. R is used as given (see project / is_valid)."""
    g = G.info
    r = g.rotation_block
    _check_mat(g, "from_rt", R, r, r, "rotation matrix")
    _check_vec(g, "from_rt", t, r, "translation")
    _check_same(g, "from_rt", R, t)
    _batch(g, "from_rt", (R, 2), (t, 1))
    return _rt_matrix(R, t, torch.ones((), dtype=R.dtype, device=R.device))


def to_rt(G, X):
    """(R (..., r, r), t (..., r)) of X = [R t; 0 1]."""
    g = G.info
    n, r = g.matrix_size, g.rotation_block
    _check_mat(g, "to_rt", X, n, n, "group element")
    return X[..., :r, :r], X[..., :r, r]


def from_vec7(G, v):
    """SE3 element from (tx, ty, tz, qx, qy, qz, qw) (..., 7): the layout of lietorch's
    SE3.data, PyPose's SE3 LieTensor and TUM trajectory files. q is normalised."""
    g = G.info
    _check_vec(g, "from_vec7", v, 7, "vector")
    return _rt_matrix(_quat_to_matrix(v[..., 3:]), v[..., :3], torch.ones((), dtype=v.dtype, device=v.device))


def to_vec7(G, X):
    """(tx, ty, tz, qx, qy, qz, qw) (..., 7) of an SE3 element, qw >= 0."""
    g = G.info
    _check_mat(g, "to_vec7", X, 4, 4, "group element")
    return torch.cat((X[..., :3, 3], _matrix_to_quat(X[..., :3, :3])), -1)


def from_srt(G, s, R, t):
    """Sim3 / Sim2 element from the [sR t; 0 1] convention (acting as s R p + t).

    torchlie's element [R t'; 0 1/s'] acts as s'(R p + t') = s' R p + s' t', so s' = s and
    t' = t / s: the element is [R t/s; 0 1/s] = [sR t; 0 1] / s. s (...) positive (a tensor or a
    Python number), R (..., r, r), t (..., r); the batch dimensions broadcast."""
    g = G.info
    r = g.rotation_block
    if isinstance(s, (int, float)) and not isinstance(s, bool) and isinstance(R, torch.Tensor):
        s = torch.tensor(float(s), dtype=R.dtype, device=R.device)
    _check_float(g, "from_srt", s, "scale")
    _check_mat(g, "from_srt", R, r, r, "rotation matrix")
    _check_vec(g, "from_srt", t, r, "translation")
    _check_same(g, "from_srt", s, R, t)
    _batch(g, "from_srt", (s, 0), (R, 2), (t, 1))
    return _rt_matrix(R, t / s[..., None], 1 / s)


def to_srt(G, X):
    """(s (...), R (..., r, r), t (..., r)) with X acting as s R p + t ([sR t; 0 1] = s X)."""
    g = G.info
    n, r = g.matrix_size, g.rotation_block
    _check_mat(g, "to_srt", X, n, n, "group element")
    s = 1 / X[..., r, r]
    return s, X[..., :r, :r], s[..., None] * X[..., :r, r]


def from_vec8(G, v):
    """Sim3 element from (tx, ty, tz, qx, qy, qz, qw, s) (..., 8): lietorch's Sim3.data and
    PyPose's Sim3 LieTensor, acting as s R p + t. q is normalised, s > 0."""
    g = G.info
    _check_vec(g, "from_vec8", v, 8, "vector")
    s = v[..., 7]
    return _rt_matrix(_quat_to_matrix(v[..., 3:7]), v[..., :3] / s[..., None], 1 / s)


def to_vec8(G, X):
    """(tx, ty, tz, qx, qy, qz, qw, s) (..., 8) of a Sim3 element, qw >= 0."""
    g = G.info
    _check_mat(g, "to_vec8", X, 4, 4, "group element")
    s = 1 / X[..., 3, 3]
    return torch.cat((s[..., None] * X[..., :3, 3], _matrix_to_quat(X[..., :3, :3]), s[..., None]), -1)


# ---------------------------------------------------------------------------------- SE2 / SO2
def _rot2(c, s):
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def from_xytheta(G, v):
    """SE2 element [R(theta) (x, y); 0 1] (..., 3, 3) from (x, y, theta) (..., 3).

    (x, y) is the translation itself, not the tangent's u: from_xytheta(v) != exp(v) unless
    theta = 0."""
    g = G.info
    _check_vec(g, "from_xytheta", v, 3, "pose (x, y, theta)")
    R = _rot2(torch.cos(v[..., 2]), torch.sin(v[..., 2]))
    return _rt_matrix(R, v[..., :2], torch.ones((), dtype=v.dtype, device=v.device))


def to_xytheta(G, X):
    """(x, y, theta) (..., 3) of an SE2 element, theta = atan2(R10, R00) in (-pi, pi]."""
    g = G.info
    _check_mat(g, "to_xytheta", X, 3, 3, "group element")
    th = torch.atan2(X[..., 1, 0], X[..., 0, 0])
    return torch.cat((X[..., :2, 2], th[..., None]), -1)


def from_complex(G, z):
    """SO2 element [[c, -s], [s, c]] from z = c + i s: a complex tensor (...) or a real
    tensor (..., 2) holding (c, s). z is normalised (gradient orthogonal to z, 1 / |z|);
    z = 0 gives NaN."""
    g = G.info
    _check_float(g, "from_complex", z, "complex number", allow_complex=True)
    if z.is_complex():
        z = torch.view_as_real(z)
    elif z.dim() < 1 or z.shape[-1] != 2:
        raise ValueError(f"{g.name}.from_complex: expected a complex tensor (...) or a real tensor of shape "
                         f"(..., 2), got {_shape(z)}")
    z = z / torch.linalg.vector_norm(z, dim=-1, keepdim=True)
    return _rot2(z[..., 0], z[..., 1])


def to_complex(G, R):
    """The unit complex number cos(theta) + i sin(theta) of an SO2 element, as a complex tensor
    (...) (complex64 for float32, complex128 for float64); torch.view_as_real of it is the
    (..., 2) real (cos, sin) form."""
    g = G.info
    _check_mat(g, "to_complex", R, 2, 2, "group element")
    return torch.complex(R[..., 0, 0], R[..., 1, 0])


# ---------------------------------------------------------------------------------- every group
def between(G, X, Y):
    """X^-1 Y (the relative element taking X's frame to Y's), batch dimensions broadcast."""
    return G.compose(G.inv(X), Y)


def local(G, X, Y):
    """log(X^-1 Y): the right-tangent delta with Y = X exp(delta) (= plus(X, delta))."""
    return G.log(between(G, X, Y))


def plus(G, X, d, side="right"):
    """X exp(d) (side="right", the body-frame update) or exp(d) X (side="left", = retract)."""
    _check_side(G.info, "plus", side)
    return G.compose(X, G.exp(d)) if side == "right" else G.compose(G.exp(d), X)


def tangent_grad(G, X, grad_X, side="left"):
    """Gradient with respect to the tangent perturbation d at d = 0 of L(exp(d) X) (side="left")
    or L(X exp(d)) (side="right"), from the ambient gradient grad_X = dL/dX (..., n, n):
    left: gamma_i = <G_i, grad_X X^T>, right: gamma_i = <G_i, X^T grad_X> (generators G_i,
    <A, B> = sum of A * B). Returns (..., k); the batch dimensions broadcast."""
    g = G.info
    n = g.matrix_size
    _check_side(g, "tangent_grad", side)
    _check_mat(g, "tangent_grad", X, n, n, "group element")
    _check_mat(g, "tangent_grad", grad_X, n, n, "gradient")
    _check_same(g, "tangent_grad", X, grad_X)
    _batch(g, "tangent_grad", (X, 2), (grad_X, 2))
    M = grad_X @ X.transpose(-1, -2) if side == "left" else X.transpose(-1, -2) @ grad_X
    gens = G.generators(dtype=X.dtype, device=X.device)
    return torch.einsum("kab,...ab->...k", gens, M)


# ---------------------------------------------------------------------------------- point-set alignment
def align(G, p, q, weights=None):
    """The element X minimising sum_i w_i |act(X, p_i) - q_i|^2 over the group (Kabsch for
    SO2 / SO3 (no translation), Kabsch with centring for SE2 / SE3, Umeyama with scale for
    Sim2 / Sim3). p, q (..., P, d), weights (..., P) non-negative (default 1); the batch
    dimensions broadcast. Reflection-safe: the rotation has det +1 (the last singular direction
    is flipped when the optimal orthogonal matrix would be a reflection). Differentiable where the
    cross-covariance's singular values are distinct (the SVD's gradient); degenerate point sets
    (collinear, coincident) give one of the minimisers; Sim2 / Sim3 of coincident points (no
    spread to fix the scale) give NaN."""
    g = G.info
    d, r = g.point_dim, g.rotation_block
    for name, t in (("p", p), ("q", q)):
        _check_float(g, "align", t, "point set " + name)
        if t.dim() < 2 or t.shape[-1] != d:
            raise ValueError(f"{g.name}.align: expected a point set {name} of shape (..., P, {d}), got {_shape(t)}")
    if q.shape[-2] != p.shape[-2]:
        raise ValueError(f"{g.name}.align: expected q of shape (..., {p.shape[-2]}, {d}) (as many points as p), "
                         f"got {_shape(q)}")
    if weights is None:
        weights = torch.ones(p.shape[-2:-1], dtype=p.dtype, device=p.device)
    _check_vec(g, "align", weights, p.shape[-2], "weights")
    _check_same(g, "align", p, q, weights)
    _batch(g, "align", (p, 2), (q, 2), (weights, 1))
    w = weights[..., :, None]
    W = w.sum(-2, keepdim=True)                                  # (..., 1, 1)
    centred = g.matrix_size > r
    if centred:
        mp, mq = (w * p).sum(-2, keepdim=True) / W, (w * q).sum(-2, keepdim=True) / W
        pc, qc = p - mp, q - mq
    else:
        pc, qc = p, q
    C = (w * qc).transpose(-1, -2) @ pc / W                      # (..., d, d) cross-covariance
    U, S, Vh = torch.linalg.svd(C)
    sign = torch.sign(torch.linalg.det(U @ Vh)).detach()
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    D = torch.cat((torch.ones(sign.shape + (d - 1,), dtype=C.dtype, device=C.device), sign[..., None]), -1)
    R = U @ (D[..., :, None] * Vh)
    if not centred:
        return R
    one = torch.ones((), dtype=p.dtype, device=p.device)
    if g.last_row == "scale":
        var_p = (w * pc * pc).sum((-2, -1)) / W[..., 0, 0]
        s = (S * D).sum(-1) / var_p
        # coincident points: the spread is the rounding of the centring (or zero), no scale
        # is determined, and s would be a quotient of rounding errors: NaN instead
        eps = torch.finfo(p.dtype).eps
        spread_floor = (4 * eps) ** 2 * (w * p * p).sum((-2, -1)) / W[..., 0, 0]
        s = torch.where(var_p <= spread_floor, torch.full_like(s, float("nan")), s)
        t = mq[..., 0, :] - s[..., None] * (R @ mp[..., 0, :, None])[..., 0]
        return _rt_matrix(R, t / s[..., None], 1 / s)
    t = mq[..., 0, :] - (R @ mp[..., 0, :, None])[..., 0]
    return _rt_matrix(R, t, one)


_COMMON = (between, local, plus, tangent_grad)
_SPECIFIC = {
    "SO2": (from_complex, to_complex, align),
    "SE2": (from_xytheta, to_xytheta, from_rt, to_rt, align),
    "Sim2": (from_srt, to_srt, align),
    "SO3": (from_quaternion, to_quaternion, from_euler, to_euler, align),
    "SE3": (from_rt, to_rt, from_vec7, to_vec7, align),
    "Sim3": (from_srt, to_srt, from_vec8, to_vec8, align),
    "SL3": (_estimation.dlt,),
}


def install(G) -> None:
    """Binds the format functions of G's group (and the common ones) as methods of G."""
    for fn in _COMMON + _SPECIFIC.get(G.name, ()):
        setattr(G, fn.__name__, types.MethodType(_autocast.policy(fn), G))

"""Shared fixtures, the op table and independent references for the torchlie test-suite.

The references are written from the reference note (Eade, "Lie Groups for Computer Vision")
and do NOT use the implementation: generators are transcribed from the note, group elements
are built as torch.linalg.matrix_exp(hat(v)) in float64, inverses with torch.linalg.inv,
adjoints by conjugation (eq 17), Jacobians by autograd of matrix_exp, high-precision values with
mpmath; torchlie.testing's helpers are checked against them (tests/test_testing.py).

The curated hard tangents are torchlie.testing.hard_tangents (identity, tiny, near pi, large
translation and scale, Sophus-style) followed by the suite's own cases. The op / argument table
of the public API (API_ARGS) is built from torchlie's op table (torchlie/_optable.py, whose
argument kinds test_ops_registration.py checks against the C++ schemas), with input builders
per argument kind (make_input, standard_inputs).
"""
from __future__ import annotations

import math
import os
import sys
from typing import Dict, List, Tuple

import pytest
import torch



# The suite uses tiny tensors: intra-op threads only add overhead (and thrash on a loaded
# 2-core machine). test_groups.py::test_large_batch_multithreaded re-enables them.
torch.set_num_threads(int(os.environ.get("TORCHLIE_TEST_THREADS", "1")))

GROUP_NAMES = ["SO2", "SE2", "Sim2", "Aff2", "SL3", "SO3", "SE3", "Sim3"]

# (dof k, matrix size n, point dim d)
DIMS = {
    "SO2": (1, 2, 2),
    "SE2": (3, 3, 2),
    "Sim2": (4, 3, 2),
    "Aff2": (6, 3, 2),
    "SL3": (8, 3, 2),
    "SO3": (3, 3, 3),
    "SE3": (6, 4, 3),
    "Sim3": (7, 4, 3),
}

# Which tangent coordinates are translation / rotation / log-scale (lambda).
TRANS = {"SE2": [0, 1], "Sim2": [0, 1], "Aff2": [0, 1], "SL3": [0, 1],
         "SE3": [0, 1, 2], "Sim3": [0, 1, 2]}
ROT = {"SO2": [0], "SE2": [2], "Sim2": [2], "SO3": [0, 1, 2], "SE3": [3, 4, 5],
       "Sim3": [3, 4, 5]}
SCALE = {"Sim2": 3, "Sim3": 6, "Aff2": 3, "SL3": 3}
ROTATION_GROUPS = ["SO2", "SE2", "Sim2", "SO3", "SE3", "Sim3"]


# --------------------------------------------------------------------------------------
# Generators, transcribed from the note (eq 38, 49, 58, 73-74, 85-87, 95, 115 + 118, 133 + 151)
# --------------------------------------------------------------------------------------
def _m(rows):
    return torch.tensor(rows, dtype=torch.float64)


def _skew3(a, b, c):
    # eq 98: alg(a, b, c) = [[0, -c, b], [c, 0, -a], [-b, a, 0]]
    return [[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]]


def _embed(block, n):
    out = torch.zeros(n, n, dtype=torch.float64)
    b = _m(block)
    out[: b.shape[0], : b.shape[1]] = b
    return out


def _E(n, i, j, val=1.0):
    out = torch.zeros(n, n, dtype=torch.float64)
    out[i, j] = val
    return out


def _note_generators(name: str) -> torch.Tensor:
    R2 = [[0.0, -1.0], [1.0, 0.0]]
    if name == "SO2":
        g = [_m(R2)]
    elif name == "SE2":
        g = [_E(3, 0, 2), _E(3, 1, 2), _embed(R2, 3)]
    elif name == "Sim2":
        g = [_E(3, 0, 2), _E(3, 1, 2), _embed(R2, 3), _E(3, 2, 2, -1.0)]
    elif name == "Aff2":
        g = [_E(3, 0, 2), _E(3, 1, 2), _embed(R2, 3),
             _embed([[1.0, 0.0], [0.0, 1.0]], 3),
             _embed([[1.0, 0.0], [0.0, -1.0]], 3),
             _embed([[0.0, 1.0], [1.0, 0.0]], 3)]
    elif name == "SL3":
        g = [_E(3, 0, 2), _E(3, 1, 2), _embed(R2, 3),
             _m([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -2.0]]),
             _embed([[1.0, 0.0], [0.0, -1.0]], 3),
             _embed([[0.0, 1.0], [1.0, 0.0]], 3),
             _E(3, 2, 0), _E(3, 2, 1)]
    elif name == "SO3":
        g = [_m(_skew3(1, 0, 0)), _m(_skew3(0, 1, 0)), _m(_skew3(0, 0, 1))]
    elif name in ("SE3", "Sim3"):
        # eq 118: alg(u, w) = [w_x, u; 0, 0]  (eq 151 adds -lambda at (3,3) for Sim3)
        g = [_E(4, 0, 3), _E(4, 1, 3), _E(4, 2, 3),
             _embed(_skew3(1, 0, 0), 4), _embed(_skew3(0, 1, 0), 4), _embed(_skew3(0, 0, 1), 4)]
        if name == "Sim3":
            g.append(_E(4, 3, 3, -1.0))
    else:  # pragma: no cover
        raise KeyError(name)
    return torch.stack(g)


NOTE_GENERATORS = {name: _note_generators(name) for name in GROUP_NAMES}


def gens(name, dtype=torch.float64):
    return NOTE_GENERATORS[name].to(dtype)


def hat_ref(name, v):
    G = gens(name, v.dtype).to(v.device)
    return torch.einsum("...i,ijk->...jk", v, G)


def vee_ref(name, M):
    G = gens(name, M.dtype).to(M.device)
    num = torch.einsum("ijk,...jk->...i", G, M)
    den = (G * G).sum((-1, -2))
    return num / den


def exp_ref(name, v):
    """The definition: matrix exponential of alg(v)."""
    return torch.linalg.matrix_exp(hat_ref(name, v))


def inv_ref(X):
    return torch.linalg.inv(X)


def adjoint_ref(name, X):
    """Adj_X by conjugation (eq 17): column j = vee(X G_j X^-1)."""
    G = gens(name, X.dtype)
    Xi = torch.linalg.inv(X)
    cols = [vee_ref(name, X @ G[j] @ Xi) for j in range(G.shape[0])]
    return torch.stack(cols, dim=-1)


def act_ref(name, X, p):
    """Homogeneous definition of the action."""
    k, n, d = DIMS[name]
    if p.shape[-1] == n:
        return (X @ p.unsqueeze(-1)).squeeze(-1)
    ph = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)
    q = (X @ ph.unsqueeze(-1)).squeeze(-1)
    return q[..., :d] / q[..., d:]


def jr_jl_ref(name, v):
    """(jr, jl) of one tangent v (k,): jr = d/dδ vee(exp(v)^-1 exp(v+δ)), jl = d/dδ
    vee(exp(v+δ) exp(v)^-1) at δ=0, by autograd of matrix_exp.

    log is linear (== vee) to first order at the identity, so no logm is needed."""
    k = DIMS[name][0]
    E = exp_ref(name, v)
    Ei = torch.linalg.inv(E)
    D = torch.autograd.functional.jacobian(lambda d: exp_ref(name, v + d),
                                           torch.zeros(k, dtype=torch.float64))  # (n,n,k)
    D = D.permute(2, 0, 1)  # (k,n,n)
    jr = vee_ref(name, Ei @ D).T
    jl = vee_ref(name, D @ Ei).T
    return jr, jl


def rel_err(a, b):
    """Frobenius relative error per batch element (over the trailing matrix/vector dims)."""
    a = a.to(torch.float64)
    b = b.to(torch.float64)
    diff = (a - b).flatten(start_dim=a.dim() - (2 if a.dim() >= 2 else 1))
    ref = b.flatten(start_dim=b.dim() - (2 if b.dim() >= 2 else 1))
    return diff.norm(dim=-1) / ref.norm(dim=-1).clamp_min(1e-300)


def max_rel(a, b):
    """Whole-tensor Frobenius relative error."""
    a = a.to(torch.float64)
    b = b.to(torch.float64)
    return ((a - b).norm() / b.norm().clamp_min(1e-300)).item()


def max_abs(a, b):
    return (a.to(torch.float64) - b.to(torch.float64)).abs().max().item() if a.numel() else 0.0


# the marker of the tests that take over 5 s (pyproject.toml; the plain command runs them too)
SLOW = pytest.mark.slow


def slow_params(values, slow):
    """values as pytest params, those in ``slow`` marked slow."""
    return [pytest.param(v, marks=SLOW) if v in slow else v for v in values]


# --------------------------------------------------------------------------------------
# Curated hard tangents (Sophus-style)
# --------------------------------------------------------------------------------------
def normal_equations_output_gradients(G, B, seed=5):
    """Random float64 gradients of a normal-equations op's three sums (JtWJ (B, k, k), JtWr
    (B, k), cost (B,)) for B problems; JtWJ's is not symmetric."""
    gen = torch.Generator().manual_seed(seed)
    k = G.dof
    return (torch.randn(B, k, k, generator=gen, dtype=torch.float64),
            torch.randn(B, k, generator=gen, dtype=torch.float64), torch.randn(B, generator=gen, dtype=torch.float64))


def _rng(seed):
    g = torch.Generator().manual_seed(seed)
    return g


def _unit(k, seed):
    g = _rng(seed)
    v = torch.randn(k, generator=g, dtype=torch.float64)
    return v / v.norm()


def _ordinary(name, seed=0, scale=0.5):
    k = DIMS[name][0]
    g = _rng(1000 + seed + 17 * GROUP_NAMES.index(name))
    v = scale * torch.randn(k, generator=g, dtype=torch.float64)
    return v


def _set_rot_angle(name, v, angle, seed=0):
    v = v.clone()
    idx = ROT[name]
    if len(idx) == 1:
        v[idx[0]] = angle
    else:
        axis = _unit(3, 77 + seed)
        v[idx] = angle * axis
    return v


def curated_tangents(name) -> List[Tuple[str, torch.Tensor]]:
    """(label, tangent float64 (k,)) pairs: the hard elements for `name`: torchlie.testing's
    hard_tangents (identity, tiny tangents, angles near pi, large translation and scale, SL3 / Aff2
    eigenvalues near the negative axis), then the suite's own cases."""
    import torchlie
    import torchlie.testing

    k = DIMS[name][0]
    labels, V = torchlie.testing.hard_tangents(getattr(torchlie, name))
    out = list(zip(labels, V.unbind(0)))
    out += [
        ("tiny1e-8", 1e-8 * _unit(k, 1)),
        ("small1e-4", 1e-4 * _unit(k, 2)),
        ("ordinary", _ordinary(name, 0)),
        ("ordinary2", _ordinary(name, 1)),
    ]
    if name in ROT:
        base = _ordinary(name, 2)
        out.append(("near_pi", _set_rot_angle(name, base, math.pi - 1e-6)))
        out.append(("near_neg_pi" if len(ROT[name]) == 1 else "near_pi_b",
                    _set_rot_angle(name, base, -(math.pi - 1e-6), seed=1)))
        if name not in ("SO2", "SO3"):
            # pure rotation and rotation-free elements
            v = torch.zeros(k, dtype=torch.float64)
            out.append(("pure_rotation", _set_rot_angle(name, v, 1.1)))
            v = _ordinary(name, 3)
            v[ROT[name]] = 0.0
            out.append(("no_rotation", v))
            v = _ordinary(name, 4)
            v[ROT[name]] = 1e-9 * _unit(len(ROT[name]), 5)
            out.append(("tiny_rotation", v))
    if name in TRANS:
        v = _ordinary(name, 5)
        if name == "SL3":
            v[6:] = 0.0  # perspective terms would make exp astronomically ill-conditioned
        v[TRANS[name]] = 1e3 * _unit(len(TRANS[name]), 6)
        out.append(("large_trans", v))
    if name in SCALE:
        for lam in (2.0, -2.0):
            v = _ordinary(name, 6)
            v[SCALE[name]] = lam
            out.append((f"scale{lam:+g}", v))
        if name in ("Sim2", "Sim3"):
            v = torch.zeros(k, dtype=torch.float64)
            v[TRANS[name]] = _ordinary(name, 7)[TRANS[name]]
            v[SCALE[name]] = 0.7
            out.append(("scale_no_rotation", v))
            v = _ordinary(name, 8)
            v[SCALE[name]] = 1e-9
            out.append(("tiny_scale", v))
            v = _ordinary(name, 9) * 1e-3
            v[SCALE[name]] = 1e-6
            out.append(("tiny_scale_small_rot", v))
    return out


CURATED: Dict[str, List[Tuple[str, torch.Tensor]]] = {n: curated_tangents(n) for n in GROUP_NAMES}


def curated_params(groups=GROUP_NAMES, exclude=()):
    """pytest params (name, label, v) with readable ids."""
    out = []
    for name in groups:
        for label, v in CURATED[name]:
            if label in exclude:
                continue
            out.append(pytest.param(name, label, v, id=f"{name}-{label}"))
    return out


def curated_batch(name, exclude=()):
    """(labels, V (m,k), X (m,n,n)) for all curated tangents of `name`."""
    items = [(l, v) for l, v in CURATED[name] if l not in exclude]
    labels = [l for l, _ in items]
    V = torch.stack([v for _, v in items])
    return labels, V, exp_ref(name, V)


def random_tangents(name, *batch, scale=0.5, seed=0):
    k = DIMS[name][0]
    g = _rng(seed + 31 * GROUP_NAMES.index(name))
    return scale * torch.randn(*batch, k, generator=g, dtype=torch.float64)


def random_elements(name, *batch, scale=0.5, seed=0):
    return exp_ref(name, random_tangents(name, *batch, scale=scale, seed=seed))


def random_points(name, *batch, homogeneous=False, seed=0):
    k, n, d = DIMS[name]
    g = _rng(500 + seed)
    m = n if homogeneous else d
    p = torch.randn(*batch, m, generator=g, dtype=torch.float64)
    if name == "SL3" and not homogeneous:
        # keep the homography's last homogeneous coordinate away from 0 (well-conditioned)
        p = 0.3 * p
    return p


def rotation_angle(name, v):
    idx = ROT.get(name)
    if idx is None:
        return 0.0
    return float(v[idx].norm())


# --------------------------------------------------------------------------------------
# mpmath high-precision matrix exponential (independent reference for hard cases)
# --------------------------------------------------------------------------------------
def expm_mp(name, v, dps=40):
    import mpmath

    with mpmath.workdps(dps):
        G = gens(name)
        k, n, _ = DIMS[name]
        vs = [mpmath.mpf(float(x)) for x in v.tolist()]
        A = mpmath.zeros(n, n)
        for i in range(k):
            for r in range(n):
                for c in range(n):
                    if G[i, r, c] != 0:
                        A[r, c] += vs[i] * mpmath.mpf(float(G[i, r, c]))
        E = mpmath.expm(A)
        return torch.tensor([[float(E[r, c]) for c in range(n)] for r in range(n)],
                            dtype=torch.float64)


def jl_inv_mp(name, v, dps=60):
    """jl(v)^-1 in mpmath from the definitions: ad_v a = vee([hat v, hat a]) (vee the least-squares
    coordinates in the note's generators), jl = phi(ad_v) = sum_n ad_v^n / (n+1)! summed until the
    terms vanish at the working precision, inverted by LU; rounded once to float64. At dps = 60 it
    is exact to float64 for cond(jl) up to ~1e40 (near the pole at rotation angle 2 pi k)."""
    import mpmath

    G = gens(name)
    k, n, _ = DIMS[name]
    with mpmath.workdps(dps):
        Gm = [mpmath.matrix(g.tolist()) for g in G]
        gram = mpmath.matrix([[mpmath.fsum(Gm[i][a, b] * Gm[j][a, b] for a in range(n) for b in range(n))
                               for j in range(k)] for i in range(k)])
        Vh = mpmath.zeros(n, n)
        for i, x in enumerate(v.tolist()):
            Vh += mpmath.mpf(float(x)) * Gm[i]
        ad = mpmath.zeros(k, k)
        for j in range(k):
            C = Vh * Gm[j] - Gm[j] * Vh
            col = mpmath.lu_solve(gram, mpmath.matrix([mpmath.fsum(Gm[i][a, b] * C[a, b] for a in range(n)
                                                                   for b in range(n)) for i in range(k)]))
            for i in range(k):
                ad[i, j] = col[i]
        J, term, m = mpmath.eye(k), mpmath.eye(k), 1
        while True:
            term = term * ad / (m + 1)
            J += term
            m += 1
            if mpmath.mnorm(term, 1) < mpmath.mpf(10) ** (-dps):
                break
        Ji = J ** -1
        return torch.tensor([[float(Ji[r, c]) for c in range(k)] for r in range(k)], dtype=torch.float64)


def inverse_adjoint_mp(name, X, dps=40):
    """Adj(X)^-1 = Adj(X^-1) of each (n, n) element of X (..., n, n), in mpmath: the adjoint by
    its definition (eq 17, conjugation X^-1 G_j X and the least-squares vee) of the exact inverse,
    rounded once to float64."""
    import mpmath

    G = gens(name)
    k, n, _ = DIMS[name]
    out = torch.empty(X.shape[:-2] + (k, k), dtype=torch.float64)
    with mpmath.workdps(dps):
        Gm = [mpmath.matrix(g.tolist()) for g in G]
        gram = mpmath.matrix([[mpmath.fsum(Gm[i][a, b] * Gm[j][a, b] for a in range(n) for b in range(n))
                               for j in range(k)] for i in range(k)])
        flat = X.reshape(-1, n, n)
        for e in range(flat.shape[0]):
            M = mpmath.matrix(flat[e].tolist())
            Mi = M ** -1
            for j in range(k):
                C = Mi * Gm[j] * M  # X^-1 G_j (X^-1)^-1
                rhs = mpmath.matrix([mpmath.fsum(Gm[i][a, b] * C[a, b] for a in range(n) for b in range(n))
                                     for i in range(k)])
                col = mpmath.lu_solve(gram, rhs)
                for i in range(k):
                    out.view(-1, k, k)[e, i, j] = float(col[i])
    return out


# --------------------------------------------------------------------------------------
# The op / argument table of the public API, built from torchlie's own op table
# (torchlie/_optable.py: each registered op's argument kinds; test_ops_registration.py checks
# those kinds against the C++ schemas of csrc/library/ops.def)
# --------------------------------------------------------------------------------------
# argument kinds: element (..., n, n), tangent (..., k), point (..., d) Euclidean, hpoint (..., n)
# homogeneous, matrix (..., n, n) any matrix, and points / weights / image_points / intrinsics of
# the normal equations
HOMOGENEOUS = {"act": "act_h", "act_jacobian": "act_jacobian_h"}
DERIVED_OPS = {"interpolate": ("element", "element"), "retract": ("element", "tangent")}
PYTHON_OPS = {"hat": ("tangent",), "vee": ("matrix",), "project": ("matrix",), "is_valid": ("element",)}


def _load_optable():
    # the file itself (pure Python): the table is readable even when the extension is not built
    import importlib.util

    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "torchlie", "_optable.py")
    spec = importlib.util.spec_from_file_location("_torchlie_optable_for_tests", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


OPTABLE = _load_optable()


def _api_table():
    JACOBIAN_KINDS, TABLE = OPTABLE.JACOBIAN_KINDS, OPTABLE.OPS
    out = {}
    for name, op in TABLE.items():
        if name == "jacobian":
            for kind in JACOBIAN_KINDS:  # one public method per Jacobian kind
                out[kind] = ("tangent",)
            continue
        out[name] = tuple(op.args)
        if name in HOMOGENEOUS:
            out[HOMOGENEOUS[name]] = tuple("hpoint" if a == "point" else a for a in op.args)
    out.update(DERIVED_OPS)
    out.update(PYTHON_OPS)
    return out


# public op name -> argument kinds; act_h / act_jacobian_h: act / act_jacobian with homogeneous
# points; jl, jr, jl_inv, jr_inv: the jacobian op's kinds; interpolate (at t = 0.3) and retract:
# compositions; hat, vee, project, is_valid: pure PyTorch
API_ARGS: Dict[str, Tuple[str, ...]] = _api_table()
# the fused normal equations: forward-only ops of the table (a solver's inner loop) whose
# arguments are per-problem point sets
NORMAL_EQUATIONS_OPS = [name for name, op in OPTABLE.OPS.items()
                        if op.out in ("normal_equations", "projected_normal_equations")]
# the ops that dispatch one registered C++ op of one element's arguments (the normal equations aside)
KERNEL_OPS = [o for o in API_ARGS if o not in DERIVED_OPS and o not in PYTHON_OPS and o not in NORMAL_EQUATIONS_OPS]


def api_ops(homogeneous=True, derived=True, python=(), normal_equations=False, only=None):
    """Public op names in table order: the kernel ops (with the homogeneous-point variants unless
    homogeneous=False), interpolate and retract (derived=True), the named pure-PyTorch ops, and
    the normal equations; ``only`` restricts to a subset."""
    ops = [o for o in KERNEL_OPS if homogeneous or not o.endswith("_h")]
    if derived:
        ops += list(DERIVED_OPS)
    ops += [o for o in PYTHON_OPS if o in python]
    if normal_equations:
        ops += NORMAL_EQUATIONS_OPS
    if only is not None:
        ops = [o for o in ops if o in only]
    return ops


def applies(name, op):
    """False for the homogeneous-point variants of SO2 / SO3 (d == n: points are already
    homogeneous, the Euclidean case covers them)."""
    k, n, d = DIMS[name]
    return not (op.endswith("_h") and n == d)


def op_params(ops, groups=GROUP_NAMES):
    """pytest params (name, op), id name-op, for every group and op that applies."""
    return [pytest.param(name, op, id=f"{name}-{op}") for name in groups for op in ops if applies(name, op)]


def method(G, op, t=0.3):
    """The public callable of op: act_h is act, interpolate is taken at t."""
    if op == "interpolate":
        return lambda X, Y: G.interpolate(X, Y, t)
    return getattr(G, op[:-2] if op.endswith("_h") else op)


def call(G, op, *args, t=0.3):
    return method(G, op, t)(*args)


def element_positions(op):
    return [i for i, kind in enumerate(API_ARGS[op]) if kind == "element"]


def build_inputs(op, make):
    """The arguments of op: make(kind, position) for each of its argument kinds."""
    return tuple(make(kind, i) for i, kind in enumerate(API_ARGS[op]))


def standard_seed(kind, position):
    """Seeds of standard_inputs: elements 1 and 2 (first, second), tangents 3, points 0."""
    return {"element": 1 + position, "tangent": 3}.get(kind, 0)


def make_input(name, kind, batch=(3,), dtype=torch.float64, scale=0.6, seed=0):
    """One argument of a kind: exp_ref of random tangents (elements), random tangents, random
    Euclidean / homogeneous points, alg(random tangent) (matrix)."""
    if kind == "element":
        t = random_elements(name, *batch, scale=scale, seed=seed)
    elif kind == "tangent":
        t = random_tangents(name, *batch, scale=scale, seed=seed)
    elif kind in ("point", "hpoint"):
        t = random_points(name, *batch, homogeneous=kind == "hpoint", seed=seed)
    elif kind == "matrix":
        t = hat_ref(name, random_tangents(name, *batch, scale=scale, seed=seed))
    else:
        raise KeyError(kind)
    return t.to(dtype)


def normal_equation_inputs(name, X, points=5):
    """(X, p, target, weight) of act_normal_equations: (B, P, d) points per problem and their
    targets, (B, P) weights."""
    p = torch.stack([random_points(name, points, seed=i) for i in range(X.shape[0])]).to(X.dtype)
    t = p + 0.01 * torch.randn(p.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(4)).to(X.dtype)
    w = torch.linspace(0.5, 1.5, p.shape[0] * p.shape[1], dtype=X.dtype).reshape(p.shape[:-1])
    return (X, p, t, w)


def projection_inputs(name, X, points=5):
    """(X, p, uv, K, weight) of project_normal_equations: (B, P, d) points with the last coordinate
    in [2, 5] (mostly in front of the camera), their projections through K plus noise, (B, d, d)
    intrinsics, (B, P) weights."""
    k, n, d = DIMS[name]
    gen = torch.Generator().manual_seed(6)
    B = X.shape[0]
    p = torch.rand(B, points, d, generator=gen, dtype=torch.float64) * 2 - 1
    p[..., -1] = 2 + 3 * torch.rand(B, points, generator=gen, dtype=torch.float64)
    K = torch.eye(d, dtype=torch.float64).expand(B, d, d).clone()
    K[:, :-1, :-1] *= 300.0
    K[:, :-1, -1] = 100.0
    uv = 100.0 + 300.0 * p[..., :-1] / p[..., -1:] + torch.randn(B, points, d - 1, generator=gen, dtype=torch.float64)
    w = torch.linspace(0.5, 1.5, B * points, dtype=torch.float64).reshape(B, points)
    return (X,) + tuple(a.to(X.dtype) for a in (p, uv, K, w))


def standard_inputs(name, op, batch=(3,), dtype=torch.float64, scale=0.6, seed=standard_seed):
    """Ordinary arguments of op for group name (float64 by default): make_input of each kind with
    seed(kind, position)."""
    if op in NORMAL_EQUATIONS_OPS:
        X = make_input(name, "element", batch, dtype, scale, seed("element", 0))
        return normal_equation_inputs(name, X) if op == "act_normal_equations" else projection_inputs(name, X)
    return build_inputs(op, lambda kind, i: make_input(name, kind, batch, dtype, scale, seed(kind, i)))


# --------------------------------------------------------------------------------------
# the reference path
# --------------------------------------------------------------------------------------
@pytest.fixture
def reference_path(monkeypatch):
    """Route CPU tensors through the path of the devices without C++ kernels (torchlie.reference
    inside autograd.Functions) by declaring only "meta" native."""
    from torchlie import _group, _ops

    monkeypatch.setattr(_ops, "_NATIVE_DEVICES", ("meta",))
    monkeypatch.setattr(_group, "_NATIVE", ("meta",))


# --------------------------------------------------------------------------------------
# implementation access
# --------------------------------------------------------------------------------------
def _import_torchlie():
    # a broken build must fail the suite loudly, never skip it
    try:
        import torchlie  # noqa: F401
        getattr(torchlie, "SE3")
        return torchlie
    except Exception as e:  # pragma: no cover
        pytest.fail(f"torchlie does not import (build it with `pip install -e . "
                    f"--no-build-isolation`): {e!r}", pytrace=False)


def group(name):
    tl = _import_torchlie()
    return getattr(tl, name)


@pytest.fixture
def torchlie_mod():
    return _import_torchlie()

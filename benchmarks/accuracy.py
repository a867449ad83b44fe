#!/usr/bin/env python
"""Accuracy of torchlie (and of its peers) against 40-digit mpmath references.

For every group G of torchlie and the ops exp, log, jl, jr, jl_inv, jr_inv and act, on sweeps of
the rotation angle theta in

    {0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-4, 1e-2, 0.3, 1, 2, 3, pi-1e-4, pi-1e-8, pi}

along several directions (Sim2/Sim3 also sweep the log-scale lambda over the same magnitudes with
both signs; Aff2/SL3, which have no rotation angle, sweep the tangent norm), this measures

    err = max over entries |got - ref| / max(1, |ref|)

of torchlie in float64 and float32, and of kornia (So2/Se2/So3/Se3), PyPose (so3/se3/sim3) and
Theseus' torchlie (SO3/SE3; only if importable from /tmp/theseus_torchlie, see load_theseus).

The references, all at DPS = 40 significant digits (independent of the implementation: the
generators are transcribed from the note, and only mpmath matrix functions are used):

* exp:   mpmath.expm(hat(v)) of the exact input v (for float32: of the float32-rounded v);
* log:   the input is X = mpmath.expm(hat(v)) correctly rounded to the dtype; the reference is
         vee(mpmath.logm(X)) of that rounded X. Where the rounded X has no real logarithm (its
         rotation eigenvalues are real and negative: theta = pi exactly, or within rounding of
         it) the reference is whichever of the two exact logarithms (v and the one with the
         rotation reflected, omega -> omega - 2 pi omega/|omega|) is closer; both are correct;
* jl, jr: the top-right block of mpmath.expm([[ad_v, I], [0, 0]]) = phi(ad_v), phi(A) =
         sum A^n/(n+1)!, and jr = phi(-ad_v) = expm(ad_v)^-1 phi(ad_v);
         jl_inv, jr_inv their mpmath inverses;
* act:   dehom(X [p; 1]) (X p for SO2/SO3) of the rounded X and p, in mpmath.

Writes docs/accuracy.md (tables) and docs/accuracy_vs_theta.png (error vs theta / |lambda| on
dense sweeps, with the Taylor-branch switch points of csrc/common.h marked: series for
theta^2 < 1 and |lambda| < 1, closed form above).

    python benchmarks/accuracy.py              # full run: ~2 min wall with 2 worker processes
    python benchmarks/accuracy.py --quick      # one direction per group, no plot, prints only
    python benchmarks/accuracy.py --jobs 1     # serial (~2 min of CPU in all)
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
import warnings
from typing import Dict, List, Optional, Sequence, Tuple

import mpmath
import numpy as np
import torch

DPS = 40
THETAS = [0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-4, 1e-2, 0.3, 1.0, 2.0, 3.0,
          math.pi - 1e-4, math.pi - 1e-8, math.pi]
GROUPS = ["SO2", "SE2", "Sim2", "Aff2", "SL3", "SO3", "SE3", "Sim3"]
OPS = ["exp", "log", "jl", "jr", "jl_inv", "jr_inv", "act"]
DIMS = {"SO2": (1, 2, 2), "SE2": (3, 3, 2), "Sim2": (4, 3, 2), "Aff2": (6, 3, 2),
        "SL3": (8, 3, 2), "SO3": (3, 3, 3), "SE3": (6, 4, 3), "Sim3": (7, 4, 3)}
ROT = {"SO2": [0], "SE2": [2], "Sim2": [2], "SO3": [0, 1, 2], "SE3": [3, 4, 5], "Sim3": [3, 4, 5]}
TRANS = {"SE2": [0, 1], "Sim2": [0, 1], "SE3": [0, 1, 2], "Sim3": [0, 1, 2]}
LAMBDA = {"Sim2": 3, "Sim3": 6}
# C++ branch switch points (csrc/common.h: kTrigSeriesT2, kExpSeriesX)
THETA_SWITCH = 1.0   # theta^2 < 1 -> series
LAMBDA_SWITCH = 1.0  # |lambda| < 1 -> series

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ------------------------------------------------------------------------------------------
# generators, transcribed from the note (eq 38, 49, 58, 73-74, 85-87, 95, 118, 151)
# ------------------------------------------------------------------------------------------
def _E(n, i, j, val=1.0):
    m = [[0.0] * n for _ in range(n)]
    m[i][j] = val
    return m


def _sum(*ms):
    n = len(ms[0])
    return [[sum(m[i][j] for m in ms) for j in range(n)] for i in range(n)]


def _skew(n, axis):  # (e_axis)_x in the top-left 3x3 block
    a, b = [(2, 1), (0, 2), (1, 0)][axis]
    return _sum(_E(n, a, b), _E(n, b, a, -1.0))


def _j(n):  # [[0, -1], [1, 0]] in the top-left block
    return _sum(_E(n, 0, 1, -1.0), _E(n, 1, 0))


GENS = {
    "SO2": [_j(2)],
    "SE2": [_E(3, 0, 2), _E(3, 1, 2), _j(3)],
    "Sim2": [_E(3, 0, 2), _E(3, 1, 2), _j(3), _E(3, 2, 2, -1.0)],
    "Aff2": [_E(3, 0, 2), _E(3, 1, 2), _j(3), _sum(_E(3, 0, 0), _E(3, 1, 1)),
             _sum(_E(3, 0, 0), _E(3, 1, 1, -1.0)), _sum(_E(3, 0, 1), _E(3, 1, 0))],
    "SL3": [_E(3, 0, 2), _E(3, 1, 2), _j(3), _sum(_E(3, 0, 0), _E(3, 1, 1), _E(3, 2, 2, -2.0)),
            _sum(_E(3, 0, 0), _E(3, 1, 1, -1.0)), _sum(_E(3, 0, 1), _E(3, 1, 0)),
            _E(3, 2, 0), _E(3, 2, 1)],
    "SO3": [_skew(3, i) for i in range(3)],
    "SE3": [_E(4, i, 3) for i in range(3)] + [_skew(4, i) for i in range(3)],
    "Sim3": [_E(4, i, 3) for i in range(3)] + [_skew(4, i) for i in range(3)] + [_E(4, 3, 3, -1.0)],
}


# ------------------------------------------------------------------------------------------
# mpmath references
# ------------------------------------------------------------------------------------------
def mp_vec(xs) -> List:
    return [mpmath.mpf(float(x)) for x in xs]


def mp_hat(name: str, v: Sequence) -> "mpmath.matrix":
    n = DIMS[name][1]
    A = mpmath.zeros(n, n)
    for i, G in enumerate(GENS[name]):
        for r in range(n):
            for c in range(n):
                if G[r][c]:
                    A[r, c] += v[i] * G[r][c]
    return A


def mp_vee(name: str, M) -> List:
    n = DIMS[name][1]
    out = []
    for G in GENS[name]:
        num = sum((G[r][c] * M[r, c] for r in range(n) for c in range(n) if G[r][c]), mpmath.mpf(0))
        den = sum(G[r][c] ** 2 for r in range(n) for c in range(n))
        out.append(num / den)
    return out


def mp_exp(name: str, v: Sequence, dps: int = DPS):
    with mpmath.workdps(dps):
        return mpmath.expm(mp_hat(name, mp_vec(v)))


def mp_ad(name: str, v: Sequence):
    k = DIMS[name][0]
    H = mp_hat(name, v)
    A = mpmath.zeros(k, k)
    for j in range(k):
        e = [mpmath.mpf(1) if i == j else mpmath.mpf(0) for i in range(k)]
        Gj = mp_hat(name, e)
        col = mp_vee(name, H * Gj - Gj * H)
        for i in range(k):
            A[i, j] = col[i]
    return A


def mp_jacobians(name: str, v: Sequence, dps: int = DPS) -> Dict[str, "mpmath.matrix"]:
    """jl = phi(ad_v), jr = phi(-ad_v) = expm(ad_v)^-1 phi(ad_v), and their inverses."""
    k = DIMS[name][0]
    with mpmath.workdps(dps):
        A = mp_ad(name, mp_vec(v))
        B = mpmath.zeros(2 * k, 2 * k)
        for i in range(k):
            for j in range(k):
                B[i, j] = A[i, j]
            B[i, k + i] = mpmath.mpf(1)
        E = mpmath.expm(B)
        eA = E[0:k, 0:k]
        jl = E[0:k, k:2 * k]
        jr = mpmath.inverse(eA) * jl
        return {"jl": jl, "jr": jr, "jl_inv": mpmath.inverse(jl), "jr_inv": mpmath.inverse(jr)}


def mp_act(name: str, X: Sequence[Sequence[float]], p: Sequence[float], dps: int = DPS) -> List:
    _, n, d = DIMS[name]
    with mpmath.workdps(dps):
        Xm = mpmath.matrix([[mpmath.mpf(float(x)) for x in row] for row in X])
        ph = mp_vec(p) + ([mpmath.mpf(1)] if len(p) < n else [])
        q = Xm * mpmath.matrix(ph)
        if len(p) < n:
            return [q[i] / q[d] for i in range(d)]
        return [q[i] for i in range(n)]


def _translation_map(name: str, v: List):
    """The matrix A with translation(exp(hat(w, lambda, u))) = A u, in mpmath."""
    k, n, _ = DIMS[name]
    tr = TRANS[name]
    A = mpmath.zeros(len(tr), len(tr))
    for j, tj in enumerate(tr):
        e = list(v)
        for t in tr:
            e[t] = mpmath.mpf(0)
        e[tj] = mpmath.mpf(1)
        E = mpmath.expm(mp_hat(name, e))
        for i in range(len(tr)):
            A[i, j] = E[i, n - 1]
    return A


def mp_log_candidates(name: str, v: Sequence[float], dps: int = DPS) -> List[List]:
    """The exact logarithms of exp(hat(v)) that are principal when the rotation angle is pi:
    v itself and, for the rotation groups, the one with omega -> omega (1 - 2 pi/|omega|)
    (translation re-solved so that the exponential is unchanged)."""
    with mpmath.workdps(dps):
        vm = mp_vec(v)
        out = [vm]
        if name not in ROT:
            return out
        idx = ROT[name]
        th = mpmath.sqrt(sum(vm[i] ** 2 for i in idx))
        if th == 0:
            return out
        alt = list(vm)
        for i in idx:
            alt[i] = vm[i] * (1 - 2 * mpmath.pi / th)
        if name in TRANS:
            tr = TRANS[name]
            A = _translation_map(name, vm)
            B = _translation_map(name, alt)
            u = B ** -1 * (A * mpmath.matrix([vm[i] for i in tr]))
            for j, i in enumerate(tr):
                alt[i] = u[j]
        out.append(alt)
        return out


def mp_log(name: str, X: Sequence[Sequence[float]], v_exact: Sequence[float], dps: int = DPS) -> List[List]:
    """Reference logarithms (a list of acceptable answers) of the float matrix X, which is
    exp(hat(v_exact)) rounded to some dtype: vee(logm(X)) when X has a real principal
    logarithm, else the candidates of mp_log_candidates."""
    with mpmath.workdps(dps):
        Xm = mpmath.matrix([[mpmath.mpf(float(x)) for x in row] for row in X])
        try:
            L = mpmath.logm(Xm)
            imag = max(abs(mpmath.im(L[r, c])) for r in range(L.rows) for c in range(L.cols))
            scale = max(1, max(abs(L[r, c]) for r in range(L.rows) for c in range(L.cols)))
            if imag <= mpmath.mpf(10) ** (-(dps // 2)) * scale:
                Lr = mpmath.matrix([[mpmath.re(L[r, c]) for c in range(L.cols)] for r in range(L.rows)])
                return [mp_vee(name, Lr)]
        except (ZeroDivisionError, TypeError, ValueError):
            # mpmath's Denman-Beavers square root hits a singular iterate when X has a
            # pair of eigenvalues at -1 (theta = pi): no real principal log
            pass
        return mp_log_candidates(name, v_exact, dps)


def to_float(M) -> np.ndarray:
    if isinstance(M, list):
        return np.array([float(x) for x in M])
    return np.array([[float(M[r, c]) for c in range(M.cols)] for r in range(M.rows)])


def err(got, ref) -> float:
    """max over entries of |got - ref| / max(1, |ref|); inf if got is not finite."""
    got = np.asarray(got, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if got.shape != ref.shape:
        raise ValueError(f"shape mismatch {got.shape} vs {ref.shape}")
    if not np.all(np.isfinite(got)):
        return math.inf
    if got.size == 0:
        return 0.0
    return float(np.max(np.abs(got - ref) / np.maximum(1.0, np.abs(ref))))


def log_err(got, refs: List) -> float:
    return min(err(got, to_float(r)) for r in refs)


def rounded(x: np.ndarray, dtype: torch.dtype) -> np.ndarray:
    """x rounded to dtype (correctly, from the float64 value; for a value given in mpmath the
    float64 value is already correctly rounded and float64->float32 double rounding is
    harmless at the error levels measured here)."""
    return torch.tensor(np.asarray(x, dtype=np.float64), dtype=torch.float64).to(dtype).double().numpy()


# ------------------------------------------------------------------------------------------
# sweeps
# ------------------------------------------------------------------------------------------
class Point:
    __slots__ = ("group", "sweep", "theta", "lam", "direction", "v")

    def __init__(self, group, sweep, theta, lam, direction, v):
        self.group, self.sweep, self.theta, self.lam, self.direction = group, sweep, theta, lam, direction
        self.v = np.asarray(v, dtype=np.float64)

    def label(self):
        s = f"{self.group} {self.sweep} dir{self.direction} theta={self.theta:.17g}"
        if self.lam is not None:
            s += f" lambda={self.lam:.17g}"
        return s


_AXES = [np.array([1.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)]
_SIM_THETA_LAMBDAS = [0.0, 0.5, -1.7]   # lambda of the theta sweep, per direction
_SIM_LAMBDA_THETAS = [0.0, 0.3, 2.0]    # theta of the lambda sweep, per direction


def _axis(d, rng):
    if d < len(_AXES):
        return _AXES[d]
    a = rng.standard_normal(3)
    return a / np.linalg.norm(a)


def sweep(name: str, ndirs: int = 3, thetas: Sequence[float] = THETAS, seed: int = 0) -> List[Point]:
    """The sweep points of one group (see the module docstring)."""
    k = DIMS[name][0]
    rng = np.random.default_rng(seed + 101 * GROUPS.index(name))
    pts: List[Point] = []
    if name in ("Aff2", "SL3"):
        for d in range(ndirs):
            u = rng.standard_normal(k)
            u /= np.linalg.norm(u)
            for t in thetas:
                pts.append(Point(name, "norm", t, None, d, t * u))
        return pts
    ndirs_rot = 2 if name == "SO2" else ndirs
    for d in range(ndirs_rot):
        axis = _axis(d, rng)
        sign = -1.0 if d % 2 else 1.0
        u = rng.standard_normal(len(TRANS.get(name, [])))
        lam = _SIM_THETA_LAMBDAS[d % 3] if name in LAMBDA else None
        for t in thetas:
            v = np.zeros(k)
            idx = ROT[name]
            v[idx] = sign * t if len(idx) == 1 else t * axis
            if name in TRANS:
                v[TRANS[name]] = u
            if lam is not None:
                v[LAMBDA[name]] = lam
            pts.append(Point(name, "theta", t, lam, d, v))
    if name in LAMBDA:
        for d in range(ndirs):
            axis = _axis(d, rng)
            u = rng.standard_normal(len(TRANS[name]))
            th = _SIM_LAMBDA_THETAS[d % 3]
            for m in thetas:
                for s in ((1.0,) if m == 0 else (1.0, -1.0)):
                    v = np.zeros(k)
                    idx = ROT[name]
                    v[idx] = th if len(idx) == 1 else th * axis
                    v[TRANS[name]] = u
                    v[LAMBDA[name]] = s * m
                    pts.append(Point(name, "lambda", th, s * m, d, v))
    return pts


def act_point(name: str) -> np.ndarray:
    """A fixed Euclidean point for act (kept small for SL3 so that the homography's w stays
    away from 0)."""
    d = DIMS[name][2]
    p = np.array([0.3, -0.5, 0.8])[:d]
    return 0.3 * p if name == "SL3" else p


# ------------------------------------------------------------------------------------------
# references for a list of points (cached: float32 inputs often equal float64 ones)
# ------------------------------------------------------------------------------------------
class Refs:
    def __init__(self, dps: int = DPS):
        self.dps = dps
        self._exp: Dict = {}
        self._jac: Dict = {}
        self._log: Dict = {}

    def exp(self, name, v) -> "mpmath.matrix":
        key = (name, tuple(np.asarray(v, dtype=np.float64).tolist()))
        if key not in self._exp:
            self._exp[key] = mp_exp(name, v, self.dps)
        return self._exp[key]

    def jac(self, name, v) -> Dict:
        key = (name, tuple(np.asarray(v, dtype=np.float64).tolist()))
        if key not in self._jac:
            self._jac[key] = mp_jacobians(name, v, self.dps)
        return self._jac[key]

    def log(self, name, X, v_exact) -> List:
        Xl = np.asarray(X, dtype=np.float64)
        key = (name, tuple(Xl.ravel().tolist()), tuple(np.asarray(v_exact).tolist()))
        if key not in self._log:
            self._log[key] = mp_log(name, Xl.tolist(), v_exact, self.dps)
        return self._log[key]


def prepare(name: str, pts: List[Point], dtype: torch.dtype, refs: Refs, ops=OPS):
    """Inputs (rounded to dtype, as float64 arrays) and references for every op."""
    v_in = np.stack([rounded(p.v, dtype) for p in pts])
    X_in = np.stack([rounded(to_float(refs.exp(name, p.v)), dtype) for p in pts])
    p0 = rounded(act_point(name), dtype)
    out = {"v": v_in, "X": X_in, "p": p0, "ref": {}}
    if "exp" in ops:
        out["ref"]["exp"] = [to_float(refs.exp(name, v)) for v in v_in]
    if "log" in ops:
        out["ref"]["log"] = [refs.log(name, X, p.v) for X, p in zip(X_in, pts)]
    for kind in ("jl", "jr", "jl_inv", "jr_inv"):
        if kind in ops:
            out["ref"][kind] = [to_float(refs.jac(name, v)[kind]) for v in v_in]
    if "act" in ops:
        out["ref"]["act"] = [to_float(mp_act(name, X.tolist(), p0.tolist(), refs.dps)) for X in X_in]
    return out


# ------------------------------------------------------------------------------------------
# implementations under test
# ------------------------------------------------------------------------------------------
def torchlie_outputs(name, data, dtype, ops=OPS) -> Dict[str, np.ndarray]:
    import torchlie

    G = getattr(torchlie, name)
    v = torch.tensor(data["v"]).to(dtype)
    X = torch.tensor(data["X"]).to(dtype)
    p = torch.tensor(data["p"]).to(dtype).expand(X.shape[0], -1)
    res = {}
    with torch.no_grad():
        for op in ops:
            if op == "exp":
                r = G.exp(v)
            elif op == "log":
                r = G.log(X)
            elif op == "act":
                r = G.act(X, p)
            else:
                r = getattr(G, op)(v)
            res[op] = r.double().numpy()
    return res


def _peer_fns(peer: str, name: str, dtype, mods):
    """op -> callable(v, X, p) of a peer library, in our conventions (matrices, tangent order
    (translation, rotation[, log-scale]))."""
    if peer == "kornia":
        from kornia.geometry.liegroup import So2, Se2, So3, Se3
        cls = {"SO2": So2, "SE2": Se2, "SO3": So3, "SE3": Se3}[name]
        if name == "SO2":
            return {"exp": lambda v, X, p: cls.exp(v[:, 0]).matrix(),
                    "log": lambda v, X, p: cls.from_matrix(X).log().reshape(-1, 1),
                    "act": lambda v, X, p: cls.from_matrix(X) * p}
        return {"exp": lambda v, X, p: cls.exp(v).matrix(),
                "log": lambda v, X, p: cls.from_matrix(X).log(),
                "act": lambda v, X, p: cls.from_matrix(X) * p}
    if peer == "pypose":
        pp = mods["pypose"]

        def act(Xp, p):
            a = Xp.Act(p)
            return a.tensor() if hasattr(a, "tensor") else a

        if name == "SO3":
            return {"exp": lambda v, X, p: pp.so3(v).Exp().matrix(),
                    "log": lambda v, X, p: pp.mat2SO3(X, check=False).Log().tensor(),
                    "act": lambda v, X, p: act(pp.mat2SO3(X, check=False), p)}
        if name == "SE3":
            return {"exp": lambda v, X, p: pp.se3(v).Exp().matrix(),
                    "log": lambda v, X, p: pp.mat2SE3(X, check=False).Log().tensor(),
                    "act": lambda v, X, p: act(pp.mat2SE3(X, check=False), p)}
        if name == "Sim3":
            # PyPose's Sim3 matrix is [sR t; 0 1] = e^lambda * ours; its sim3 tangent
            # (rho, phi, sigma) is ours (u, omega, lambda)
            def exp(v, X, p):
                M = pp.sim3(v).Exp().matrix()
                return M.double() * torch.exp(-v[:, 6].double())[:, None, None]

            def to_pp(X):
                return pp.mat2Sim3(X / X[:, 3:4, 3:4], check=False)

            return {"exp": exp, "log": lambda v, X, p: to_pp(X).Log().tensor(),
                    "act": lambda v, X, p: act(to_pp(X), p)}
    if peer == "theseus":
        F = mods["theseus"].functional
        if name == "SO3":
            return {"exp": lambda v, X, p: F.SO3.exp(v), "log": lambda v, X, p: F.SO3.log(X),
                    "act": lambda v, X, p: F.SO3.transform(X, p)}
        if name == "SE3":
            def exp(v, X, p):
                E = F.SE3.exp(v)
                bottom = torch.zeros(E.shape[0], 1, 4, dtype=E.dtype)
                bottom[:, 0, 3] = 1
                return torch.cat([E, bottom], dim=1)
            return {"exp": exp, "log": lambda v, X, p: F.SE3.log(X[:, :3].contiguous()),
                    "act": lambda v, X, p: F.SE3.transform(X[:, :3].contiguous(), p)}
    raise KeyError((peer, name))


PEER_FAILURES: Dict[Tuple[str, str, str, str], str] = {}


def peer_outputs(peer: str, name: str, data, dtype, mods, ops=("exp", "log", "act")) -> Dict[str, np.ndarray]:
    v = torch.tensor(data["v"]).to(dtype)
    X = torch.tensor(data["X"]).to(dtype)
    p = torch.tensor(data["p"]).to(dtype).expand(X.shape[0], -1).contiguous()
    fns = _peer_fns(peer, name, dtype, mods)
    res = {}
    for op in ops:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                res[op] = torch.as_tensor(fns[op](v, X, p)).double().numpy()
            except Exception as ex:  # a peer failing is reported, not fatal
                PEER_FAILURES[(peer, name, str(dtype).replace("torch.", ""), op)] = f"{type(ex).__name__}: {ex}"[:200]
    return res


PEER_GROUPS = {"kornia": ["SO2", "SE2", "SO3", "SE3"], "pypose": ["SO3", "SE3", "Sim3"],
               "theseus": ["SO3", "SE3"]}


def load_theseus(path="/tmp/theseus_torchlie/torchlie"):
    """Theseus' torchlie (PyPI `torchlie`, installed with
    `pip install --no-deps --target /tmp/theseus_torchlie torchlie`), imported as
    `theseus_torchlie` so that it does not clash with this project. Its so3/se3 modules do
    `from torchlie.global_params import ...`: that one absolute import is aliased while it loads."""
    if not os.path.isfile(os.path.join(path, "__init__.py")):
        return None
    name = "theseus_torchlie"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, os.path.join(path, "__init__.py"),
                                                  submodule_search_locations=[path])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    gp_spec = importlib.util.spec_from_file_location(name + ".global_params", os.path.join(path, "global_params.py"))
    gp = importlib.util.module_from_spec(gp_spec)
    sys.modules[name + ".global_params"] = gp
    gp_spec.loader.exec_module(gp)
    saved = sys.modules.get("torchlie.global_params")
    sys.modules["torchlie.global_params"] = gp
    try:
        spec.loader.exec_module(mod)
    except Exception:
        for key in [k for k in sys.modules if k.startswith(name)]:
            del sys.modules[key]
        return None
    finally:
        if saved is None:
            sys.modules.pop("torchlie.global_params", None)
        else:
            sys.modules["torchlie.global_params"] = saved
    return mod


def load_peers():
    mods = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            import kornia  # noqa: F401
            mods["kornia"] = kornia
        except Exception:
            pass
        try:
            import pypose
            mods["pypose"] = pypose
        except Exception:
            pass
        th = load_theseus()
        if th is not None:
            mods["theseus"] = th
    return mods


# ------------------------------------------------------------------------------------------
# measurement
# ------------------------------------------------------------------------------------------
def errors_for(name, pts, data, outs, ops) -> Dict[str, np.ndarray]:
    """Per-point errors, op -> array (len(pts),)."""
    res = {}
    for op in ops:
        if op not in outs:
            continue
        got = outs[op]
        refs = data["ref"][op]
        if op == "log":
            e = [log_err(got[i], refs[i]) for i in range(len(pts))]
        else:
            e = [err(got[i], refs[i]) for i in range(len(pts))]
        res[op] = np.array(e)
    return res


def sweep_task(name, ndirs=3, peers=True, dtypes=("float64", "float32")):
    """All measurements of one group: (name, records, points, peer failures, seconds), with
    records[(impl, group, dtype_name, op)] = per-point errors."""
    t0 = time.time()
    torch.set_num_threads(1)
    refs = Refs()
    mods = load_peers() if peers else {}
    records = {}
    pts = sweep(name, ndirs)
    for dn in dtypes:
        dtype = getattr(torch, dn)
        data = prepare(name, pts, dtype, refs)
        outs = torchlie_outputs(name, data, dtype)
        for op, e in errors_for(name, pts, data, outs, OPS).items():
            records[("torchlie", name, dn, op)] = e
        for peer in mods:
            if name not in PEER_GROUPS[peer]:
                continue
            po = peer_outputs(peer, name, data, dtype, mods)
            for op, e in errors_for(name, pts, data, po, ("exp", "log", "act")).items():
                records[(peer, name, dn, op)] = e
    fails = {k: v for k, v in PEER_FAILURES.items() if k[1] == name}
    return name, records, pts, fails, time.time() - t0


def peer_versions(mods):
    return {k: getattr(m, "__version__", "?") for k, m in mods.items()}


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------
def fmt(x: Optional[float]) -> str:
    if x is None:
        return ""
    if not math.isfinite(x):
        return "**NaN/Inf**"
    if x == 0:
        return "0"
    return f"{x:.1e}"


def worst(records, points, impl, name, dn, op) -> Tuple[Optional[float], str]:
    e = records.get((impl, name, dn, op))
    if e is None:
        return None, ""
    i = int(np.argmax(np.where(np.isfinite(e), e, np.inf)))
    return float(e[i]), points[name][i].label()


def _switch_summary(curves) -> List[str]:
    """Max torchlie error near the series/closed-form switch points vs elsewhere (dense sweeps)."""
    rows = []
    for panel, what, lo, hi in (("a", "exp/jl vs theta", 0.8, 1.25), ("b", "log vs theta", 0.8, 1.25),
                                ("d", "Sim3 vs \\|lambda\\|", 0.8, 1.25)):
        near, far = 0.0, 0.0
        for c in curves:
            if c["panel"] != panel or not c["torchlie"]:
                continue
            for x, y in zip(c["x"], c["y"]):
                y = y if math.isfinite(y) else math.inf
                if lo <= x <= hi:
                    near = max(near, y)
                else:
                    far = max(far, y)
        rows.append(f"| {what} | {fmt(near)} | {fmt(far)} |")
    return ["## At the Taylor-branch switch points (dense float64 sweeps of the figure)", "",
            "The C++ kernels switch from series to closed form at theta^2 = 1 and |lambda| = 1 "
            "(csrc/common.h). Max torchlie error with the switch variable in [0.8, 1.25] vs elsewhere:", "",
            "| sweep | near the switch | elsewhere |", "|---|---|---|"] + rows + [""]


def markdown(records, points, mods, elapsed, failures=None, curves=None) -> str:
    """mods: peer name -> version string."""
    failures = PEER_FAILURES if failures is None else failures
    impls = ["torchlie"] + [p for p in ("kornia", "pypose", "theseus") if p in mods]
    dts = ["float64", "float32"]
    lines = [
        "# Accuracy of torchlie against 40-digit mpmath references",
        "",
        "Generated by `python benchmarks/accuracy.py` (do not edit by hand; "
        f"run took {elapsed:.0f} s wall). Error = max over the sweep and over entries of "
        "|got - ref| / max(1, |ref|). Sweeps: rotation angle theta in "
        "{0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-4, 1e-2, 0.3, 1, 2, 3, pi-1e-4, pi-1e-8, pi} along "
        "3 directions (SO2: +-theta), translations ~ N(0, 1); Sim2/Sim3 also lambda = +-(same "
        "magnitudes) at theta in {0, 0.3, 2}, and lambda in {0, 0.5, -1.7} on the theta sweep; "
        "Aff2/SL3: tangent norm over the same magnitudes along 3 random directions. "
        "SL3 and Aff2 log over the whole domain (ill-conditioned, large dilations, near the "
        "negative axis) against scipy: [accuracy-log-sl3-aff2.md](accuracy-log-sl3-aff2.md).",
        "",
        "References (mpmath, 40 digits): exp = expm(hat(v)) of the exact (dtype-rounded) input; "
        "log of X = expm(hat(v)) rounded to the dtype, reference vee(logm(X)) of that rounded X "
        "(at theta = pi, where the rounded X may have no real log, either of the two exact "
        "logarithms is accepted); jl/jr from expm([[ad_v, I], [0, 0]]), their inverses by "
        "mpmath inversion; act = dehom(X [p; 1]) of the rounded X and p.",
        "",
        "Peers: kornia " + mods.get("kornia", "(absent)")
        + " (So2/Se2/So3/Se3), PyPose " + mods.get("pypose", "(absent)")
        + " (so3/se3/sim3 Exp/Log, Act), Theseus' torchlie " + mods.get("theseus", "(not installed)")
        + " (SO3/SE3 exp/log/transform_from). Peer log and act start from the matrix "
        "(kornia `from_matrix`, PyPose `mat2SO3/mat2SE3/mat2Sim3`), so they include that "
        "conversion. An empty cell: the library has no such group/op. **NaN/Inf**: a "
        "non-finite result somewhere on the sweep.",
        "",
        "## Max error per op, group and dtype",
        "",
    ]
    head = "| op | group | " + " | ".join(f"{i} {d}" for i in impls for d in dts) + " |"
    lines.append(head)
    lines.append("|" + "---|" * (2 + len(impls) * len(dts)))
    for op in OPS:
        for name in GROUPS:
            if name not in points:
                continue
            cells = [fmt(worst(records, points, i, name, d, op)[0]) for i in impls for d in dts]
            lines.append(f"| {op} | {name} | " + " | ".join(cells) + " |")
    lines += ["", "## Where torchlie's float64 maximum is attained", "",
              "| op | group | max error | at |", "|---|---|---|---|"]
    for op in OPS:
        for name in GROUPS:
            if name not in points:
                continue
            e, where = worst(records, points, "torchlie", name, "float64", op)
            lines.append(f"| {op} | {name} | {fmt(e)} | {where} |")
    peer_rows = []
    for impl in impls[1:]:
        for op in ("exp", "log", "act"):
            for name in GROUPS:
                for d in dts:
                    e, where = worst(records, points, impl, name, d, op)
                    if e is not None and (not math.isfinite(e) or e > (1e-15 if d == "float64" else 1e-6)):
                        peer_rows.append(f"| {impl} | {op} | {name} | {d} | {fmt(e)} | {where} |")
    if peer_rows:
        lines += ["", "## Peers' large errors (float64 > 1e-15, float32 > 1e-6): where", "",
                  "| library | op | group | dtype | max error | at |", "|---|---|---|---|---|---|"] + peer_rows
    if failures:
        lines += ["", "## Peer calls that raised", ""]
        lines += [f"* {p} {g} {d} {op}: `{msg}`" for (p, g, d, op), msg in sorted(failures.items())]
    lines += ["", "## torchlie float64 error vs theta (or tangent norm; max over groups and directions)", ""]
    ths = THETAS
    lines.append("| op | " + " | ".join(_theta_label(t) for t in ths) + " |")
    lines.append("|" + "---|" * (1 + len(ths)))
    for op in ("exp", "log", "jl", "jr_inv", "act"):
        row = []
        for t in ths:
            m = 0.0
            for name in points:
                e = records.get(("torchlie", name, "float64", op))
                if e is None:
                    continue
                sel = [i for i, p in enumerate(points[name]) if p.sweep in ("theta", "norm") and p.theta == t]
                if sel:
                    m = max(m, float(np.max(e[sel])))
            row.append(fmt(m))
        lines.append(f"| {op} | " + " | ".join(row) + " |")
    lines += ["", "log is measured against vee(logm) of the rounded input, so these are the "
              "algorithm's own errors. Against the exact tangent v (panel (c) of the figure, "
              "\"log vs exact v\") the error near pi may also contain the conditioning of the "
              "logarithm there, at worst ~eps pi/(pi - theta); tests/test_accuracy.py bounds it "
              "by 1e-12 + 2e-15/(pi - theta).", ""]
    if curves:
        lines += _switch_summary(curves)
    lines += ["![error vs theta](accuracy_vs_theta.png)", ""]
    return "\n".join(lines)


def _theta_label(t):
    if t == math.pi:
        return "pi"
    if abs(t - (math.pi - 1e-4)) < 1e-12:
        return "pi-1e-4"
    if abs(t - (math.pi - 1e-8)) < 1e-15:
        return "pi-1e-8"
    return f"{t:g}"


# ------------------------------------------------------------------------------------------
# dense sweeps for the plot
# ------------------------------------------------------------------------------------------
def _dense_points(name, thetas, lam=None, axis=np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)):
    k = DIMS[name][0]
    out = []
    for t in thetas:
        v = np.zeros(k)
        idx = ROT[name]
        v[idx] = t if len(idx) == 1 else t * axis
        if name in TRANS:
            v[TRANS[name]] = np.array([0.6, -1.1, 0.4])[: len(TRANS[name])]
        if lam is not None:
            v[LAMBDA[name]] = lam
        out.append(Point(name, "theta", t, lam, 0, v))
    return out


NPTS = 36
PEER_COLOR = {"kornia": "C2", "pypose": "C3", "theseus": "C4"}
LS_OF = {"SO3": "-", "SE3": "--", "Sim3": ":", "SE2": "-."}
DENSE_TASKS = ["theta:SO3", "theta:SE3", "theta:Sim3", "theta:SE2", "pi:SO3", "pi:SE3", "lambda:0.3", "lambda:2.0"]


def _dense_thetas():
    return sorted(set(np.concatenate([np.logspace(-9, math.log10(3.0), NPTS),
                                      [0.8, 0.9, 0.95, 0.99, 1.0, 1.01, 1.05, 1.1, 1.25]]).tolist()))


def dense_task(key, peers=True):
    """Curves of one part of the figure (float64): a list of dicts (panel, x, y, label, style)."""
    torch.set_num_threads(1)
    refs = Refs()
    mods = load_peers() if peers else {}
    kind, arg = key.split(":")
    curves = []

    def add(panel, x, y, label, torchlie=True, **style):
        curves.append(dict(panel=panel, x=list(map(float, x)), y=list(map(float, y)), label=label,
                           torchlie=torchlie, style=style))

    if kind == "theta":  # panels (a) exp, jl and (b) log vs theta
        name = arg
        lam = 0.5 if name == "Sim3" else None
        thetas = _dense_thetas()
        pts = _dense_points(name, thetas, lam)
        ops = ["exp", "log", "jl"] if name != "SE2" else ["exp", "log"]
        data = prepare(name, pts, torch.float64, refs, ops=ops)
        e = errors_for(name, pts, data, torchlie_outputs(name, data, torch.float64, ops=ops), ops)
        tag = name + (f" (lambda={lam})" if lam is not None else "")
        add("a", thetas, e["exp"], f"torchlie {tag} exp", color="C0", ls=LS_OF[name])
        if "jl" in e:
            add("a", thetas, e["jl"], f"torchlie {tag} jl", color="C1", ls=LS_OF[name])
        add("b", thetas, e["log"], f"torchlie {tag} log", color="C0", ls=LS_OF[name])
        for peer in mods:
            if name in PEER_GROUPS[peer] and name in ("SO3", "SE3"):
                po = peer_outputs(peer, name, data, torch.float64, mods, ("exp", "log"))
                pe = errors_for(name, pts, data, po, ("exp", "log"))
                for op, panel in (("exp", "a"), ("log", "b")):
                    if op in pe:
                        add(panel, thetas, pe[op], f"{peer} {name} {op}", torchlie=False,
                            color=PEER_COLOR[peer], ls=LS_OF[name])
    elif kind == "pi":  # panel (c): near pi
        name = arg
        gaps = np.logspace(-1, -12, 23)
        pts = _dense_points(name, (math.pi - gaps).tolist())
        data = prepare(name, pts, torch.float64, refs, ops=["exp", "log"])
        outs = torchlie_outputs(name, data, torch.float64, ops=["exp", "log"])
        e = errors_for(name, pts, data, outs, ["exp", "log"])
        add("c", gaps, e["exp"], f"torchlie {name} exp", color="C0", ls=LS_OF[name])
        add("c", gaps, e["log"], f"torchlie {name} log vs logm(rounded X)", color="C1", ls=LS_OF[name])
        ev = [log_err(outs["log"][i], mp_log_candidates(name, p.v)) for i, p in enumerate(pts)]
        add("c", gaps, ev, f"torchlie {name} log vs exact v", color="C5", ls=LS_OF[name])
        for peer in mods:
            if name in PEER_GROUPS[peer]:
                pe = errors_for(name, pts, data, peer_outputs(peer, name, data, torch.float64, mods, ("log",)),
                                ("log",))
                if "log" in pe:
                    add("c", gaps, pe["log"], f"{peer} {name} log vs logm", torchlie=False,
                        color=PEER_COLOR[peer], ls=LS_OF[name])
    elif kind == "lambda":  # panel (d): Sim3 vs |lambda|
        th = float(arg)
        ls = "-" if th < 1 else "--"
        lams = sorted(set(np.concatenate([np.logspace(-9, math.log10(3.0), NPTS),
                                          [0.8, 0.9, 0.99, 1.0, 1.01, 1.1, 1.25]]).tolist()))
        for sgn, cols in ((1.0, ("C0", "C1", "C2")), (-1.0, ("C3", "C4", "C5"))):
            pts = []
            for m in lams:
                v = np.zeros(7)
                v[3:6] = th * np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
                v[0:3] = [0.6, -1.1, 0.4]
                v[6] = sgn * m
                pts.append(Point("Sim3", "lambda", th, sgn * m, 0, v))
            ops = ["exp", "log"] + (["jl"] if th < 1 else [])
            data = prepare("Sim3", pts, torch.float64, refs, ops=ops)
            e = errors_for("Sim3", pts, data, torchlie_outputs("Sim3", data, torch.float64, ops=ops), ops)
            sg = "+" if sgn > 0 else "-"
            for op, col in zip(ops, cols):
                add("d", lams, e[op], f"{op} theta={th} lambda={sg}|lambda|", color=col, ls=ls)
    else:
        raise KeyError(key)
    return key, curves


def draw(path, curves):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    floor = 1e-18
    fig, axes = plt.subplots(2, 2, figsize=(15, 11))
    ax = {"a": axes[0][0], "b": axes[0][1], "c": axes[1][0], "d": axes[1][1]}
    for c in curves:
        ys = np.maximum(np.asarray(c["y"], dtype=float), floor)
        ys = np.where(np.isfinite(ys), ys, 1.0)
        ax[c["panel"]].loglog(c["x"], ys, label=c["label"], lw=1.8 if c["torchlie"] else 1.0,
                              marker="." if c["torchlie"] else None, ms=3, **c["style"])
    for p, title in (("a", "(a) exp and jl vs theta"), ("b", "(b) log vs theta (reference: logm of the rounded X)")):
        ax[p].axvline(THETA_SWITCH, color="k", lw=0.8)
        ax[p].text(THETA_SWITCH * 1.05, 1e-9, "theta^2 = 1:\nseries | closed form", fontsize=8)
        ax[p].set_xlabel("theta")
        ax[p].set_title(title + " (float64)")
    gaps = np.logspace(-1, -12, 23)
    ax["c"].loglog(gaps, 2.2e-16 * math.pi / gaps, color="gray", lw=0.8,
                   label="eps pi/(pi - theta) (worst-case conditioning)")
    ax["c"].set_xlabel("pi - theta")
    ax["c"].invert_xaxis()
    ax["c"].set_title("(c) near pi (float64)")
    ax["d"].axvline(LAMBDA_SWITCH, color="k", lw=0.8)
    ax["d"].text(LAMBDA_SWITCH * 1.05, 1e-9, "|lambda| = 1:\nseries | closed form", fontsize=8)
    ax["d"].set_xlabel("|lambda|")
    ax["d"].set_title("(d) torchlie Sim3 vs |lambda| (float64)")
    for a in ax.values():
        a.set_ylabel("max rel. error (0 drawn at 1e-18)")
        a.set_ylim(floor / 2, 1e-5)
        a.legend(fontsize=6.5, ncol=2, loc="upper left")
        a.grid(True, which="major", alpha=0.3)
    fig.suptitle("torchlie and peers vs 40-digit mpmath (error = max |got - ref| / max(1, |ref|)); "
                 "torchlie's C++ switches series -> closed form at theta^2 = 1 and |lambda| = 1", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _run_task(task):
    kind, arg, ndirs, peers = task
    if kind == "sweep":
        name, dt = arg
        return ("sweep",) + sweep_task(name, ndirs, peers, dtypes=(dt,))
    return ("dense",) + dense_task(arg, peers)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one direction per group, no plot, print only")
    ap.add_argument("--groups", nargs="*", default=GROUPS)
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--jobs", type=int, default=min(4, os.cpu_count() or 1),
                    help="worker processes (default: min(4, cpu count))")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    ndirs = 1 if args.quick else 3
    peers = not args.no_peers
    # the most expensive groups first, so that the workers stay busy
    order = sorted(args.groups, key=lambda g: -{"Sim3": 9, "Sim2": 8, "SL3": 7, "SE3": 6}.get(g, 0))
    tasks = [("sweep", (g, dt), ndirs, peers) for g in order for dt in ("float64", "float32")]
    plot = not (args.quick or args.no_plot)
    if plot:
        tasks += [("dense", k, ndirs, peers) for k in DENSE_TASKS]
    if args.jobs > 1:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            results = list(pool.imap_unordered(_run_task, tasks))
    else:
        results = [_run_task(t) for t in tasks]
    records, points, failures, curves = {}, {}, {}, {}
    for r in results:
        if r[0] == "sweep":
            _, name, rec, pts, fails, secs = r
            records.update(rec)
            points[name] = pts
            failures.update(fails)
            print(f"{name} ({', '.join(sorted({k[2] for k in rec}))}): {len(pts)} points, {secs:.1f} s", flush=True)
        else:
            curves[r[1]] = r[2]
    versions = peer_versions(load_peers()) if peers else {}
    elapsed = time.time() - t0
    flat = [c for k in DENSE_TASKS for c in curves.get(k, [])]
    md = markdown(records, points, versions, elapsed, failures, flat)
    if args.quick:
        print(md)
        return
    os.makedirs(args.out, exist_ok=True)
    if plot:
        draw(os.path.join(args.out, "accuracy_vs_theta.png"), flat)
    with open(os.path.join(args.out, "accuracy.md"), "w") as f:
        f.write(md)
    print(md)
    print(f"wrote {args.out}/accuracy.md" + (" and accuracy_vs_theta.png" if plot else "") + f" in {elapsed:.0f} s")


if __name__ == "__main__":
    main()

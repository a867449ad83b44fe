"""Static description of the eight groups of the reference note (Eade, "Lie Groups
for Computer Vision"): dimensions and generators, exactly as the note defines them.

This is the single Python source of truth for generators and the groups' structural facts;
csrc/groups/<group>/<group>.h carry the same generator tables for the C++ kernels, and the
test-suite checks both against each other through exp(v) == matrix_exp(hat(v)).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple


def _E(n, i, j, val=1.0):
    m = [[0.0] * n for _ in range(n)]
    m[i][j] = val
    return m


def _add(*ms):
    n = len(ms[0])
    return [[sum(m[i][j] for m in ms) for j in range(n)] for i in range(n)]


def _skew_gen(n, axis):
    # (e_axis)_x embedded in the top-left 3x3 block of an n x n matrix (eq 95-98).
    a, b = [(2, 1), (0, 2), (1, 0)][axis]
    return _add(_E(n, a, b, 1.0), _E(n, b, a, -1.0))


def _rot2(n):
    # [[0, -1], [1, 0]] in the top-left block (eq 38, 49, 58, 73, 85).
    return _add(_E(n, 0, 1, -1.0), _E(n, 1, 0, 1.0))


@dataclass(frozen=True)
class GroupInfo:
    name: str            # public name, e.g. "SE3"
    key: str             # op prefix, e.g. "se3" -> torch.ops.torchlie.se3_exp
    dof: int             # k, tangent dimension
    matrix_size: int     # n, elements are n x n matrices
    point_dim: int       # d, Euclidean points acted on
    generators: Tuple    # k nested lists of n x n, the note's G_1 ... G_k
    compact: bool        # True for SO2/SO3 (rotation only)
    rotation_block: int  # r: the top-left r x r block is a rotation (0: none, Aff2 / SL3)
    last_row: str        # "none" (SO2, SO3, SL3), "one": [0 ... 0 1] (SE2, SE3, Aff2),
                         # "scale": [0 ... 0 1/s], s > 0 (Sim2, Sim3)
    determinant: str     # the constraint beyond the blocks: "unit" (SL3: det = 1),
                         # "positive_linear" (Aff2: det of the linear block > 0), "" otherwise
    random_by_exp: bool  # random() draws exp of a random tangent (Aff2, SL3: no Haar measure)


def _so2():
    return (_rot2(2),)


def _se2():
    return (_E(3, 0, 2), _E(3, 1, 2), _rot2(3))


def _sim2():
    return _se2() + (_E(3, 2, 2, -1.0),)


def _aff2():
    return (_E(3, 0, 2), _E(3, 1, 2), _rot2(3),
            _add(_E(3, 0, 0), _E(3, 1, 1)),
            _add(_E(3, 0, 0), _E(3, 1, 1, -1.0)),
            _add(_E(3, 0, 1), _E(3, 1, 0)))


def _sl3():
    return (_E(3, 0, 2), _E(3, 1, 2), _rot2(3),
            _add(_E(3, 0, 0), _E(3, 1, 1), _E(3, 2, 2, -2.0)),
            _add(_E(3, 0, 0), _E(3, 1, 1, -1.0)),
            _add(_E(3, 0, 1), _E(3, 1, 0)),
            _E(3, 2, 0), _E(3, 2, 1))


def _so3():
    return tuple(_skew_gen(3, i) for i in range(3))


def _se3():
    # eq 118: alg(u, w) = [w_x, u; 0, 0]. (The OCR'd eq 116 shows G4..G6 with the
    # opposite sign; eq 118 is the definition and wins, see docs/conventions.md.)
    return tuple(_E(4, i, 3) for i in range(3)) + tuple(_skew_gen(4, i) for i in range(3))


def _sim3():
    # eq 151: alg(u, w, lambda) = [w_x, u; 0, -lambda]
    return _se3() + (_E(4, 3, 3, -1.0),)


GROUPS = {
    "SO2": GroupInfo("SO2", "so2", 1, 2, 2, _so2(), True, 2, "none", "", False),
    "SE2": GroupInfo("SE2", "se2", 3, 3, 2, _se2(), False, 2, "one", "", False),
    "Sim2": GroupInfo("Sim2", "sim2", 4, 3, 2, _sim2(), False, 2, "scale", "", False),
    "Aff2": GroupInfo("Aff2", "aff2", 6, 3, 2, _aff2(), False, 0, "one", "positive_linear", True),
    "SL3": GroupInfo("SL3", "sl3", 8, 3, 2, _sl3(), False, 0, "none", "unit", True),
    "SO3": GroupInfo("SO3", "so3", 3, 3, 3, _so3(), True, 3, "none", "", False),
    "SE3": GroupInfo("SE3", "se3", 6, 4, 3, _se3(), False, 3, "one", "", False),
    "Sim3": GroupInfo("Sim3", "sim3", 7, 4, 3, _sim3(), False, 3, "scale", "", False),
}

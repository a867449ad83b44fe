"""SL(3), section 7 of the note: unit-determinant 3 x 3 matrices (homographies); exp, log, the
adjoint and the Jacobians by the generic forms (_generic.py)."""
from __future__ import annotations

from ._common import inv3x3
from ._generic import adjoint_by_conjugation, exp, jl, jl_inv, log  # noqa: F401


def inv(g, X):  # adjugate / det
    return inv3x3(X)


def adjoint(g, X):  # eq 88-91: conjugation
    return adjoint_by_conjugation(g, X, inv3x3(X))

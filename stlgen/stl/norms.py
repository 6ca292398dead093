"""Norms and shapes shared by the predicate forms (:mod:`stlgen.stl.forms`): the guarded norm of the CasADi
expressions (docs/numerics.md, "Norm predicates"), the exact norm terms on sampled signals, the dimension check of a
signal against a form's vector, and the farthest point of a box."""
from __future__ import annotations

import casadi as ca
import numpy as np

#: guard added under the square root of non-squared norms, sqrt(v.v + NORM_GUARD**2): the gradient of
#: ||v|| does not exist at v = 0 (docs/numerics.md, "Norm predicates"). The guarded value is never larger than the
#: exact norm plus NORM_GUARD, so the robustness is conservative by at most 1e-9.
NORM_GUARD = 1e-9


def guarded_norm(v: ca.SX) -> ca.SX:
    """sqrt(v.v + NORM_GUARD^2): a norm with a gradient everywhere (docs/numerics.md, "Norm predicates")."""
    return ca.sqrt(ca.dot(v, v) + NORM_GUARD**2)


def squared_norms(v: np.ndarray) -> np.ndarray:
    """v_i . v_i of every row i of a T x n array, the n products summed left to right (a loop over the few columns:
    einsum over an axis of 2 costs 5x more, per row, than two column products and a sum)."""
    if v.shape[1] == 0:
        return np.zeros(v.shape[0])
    sq = v[:, 0] * v[:, 0]
    for j in range(1, v.shape[1]):
        sq += v[:, j] * v[:, j]
    return sq


def norm_term(v: np.ndarray, squared: bool) -> np.ndarray:
    sq = squared_norms(v)
    return sq if squared else np.sqrt(sq)


def check_dimension(x: np.ndarray, vector: tuple[float, ...], agent: str, what: str) -> np.ndarray:
    vec = np.asarray(vector, dtype=float)
    if x.shape[1] != vec.size:
        raise ValueError(
            f"{what}: agent {agent!r} has state dimension {x.shape[1]}, the predicate expects {vec.size}"
        )
    return vec


def farthest(box_lo: np.ndarray, box_hi: np.ndarray, point: np.ndarray) -> float:
    """sup over the box of ||x - point||: the farthest corner, coordinate by coordinate."""
    return float(np.linalg.norm(np.maximum(np.abs(box_lo - point), np.abs(box_hi - point))))

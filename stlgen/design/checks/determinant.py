"""Assumption 1 (ii), the exact part: where does det(g_i g_i^T) vanish, against where the funnels take the agent?

g_i g_i^T is positive semi-definite everywhere, so it is positive definite at x exactly when det(g_i g_i^T)(x) != 0.
The entries of g_i are read into sympy (the same instruction-by-instruction translation the reference uses), the
determinant is simplified and factored (``sympy.factor_list``), and each factor is decided against the agent's
region (a box, :mod:`stlgen.design.funnel_region`) where its form allows:

- a polynomial in one state coordinate: its real roots (exact, ``Poly.real_roots``); a root inside the box's range
  of that coordinate is a hyperplane of zeros crossing the box;
- a polynomial of degree 1 in several coordinates: its extremes over the box are at corners; a sign change (or a
  zero) there means its zero set crosses the box;
- anything else (trigonometric factors, higher degree in several coordinates) is left to the sampled check.

A zero inside a region fails exactly. Every factor decided without a zero in any region is an exact pass of the
determinant; the sampled check of lambda_min / ||g||^2 (:mod:`stlgen.design.checks.existence`) still runs for the
conditioning.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Mapping

import sympy as sp

from stlgen.sympy_bridge import casadi_to_sympy

#: a determinant with more operations than this is not simplified or factored (left to the sampled check)
MAX_OPS = 400


@dataclass(frozen=True)
class DeterminantCheck:
    """holds: False (a zero in a region, exact), True (no factor vanishes in any region, exact), None (undecided
    for some factor: the sampled check decides)."""

    holds: bool | None
    detail: str


def _determinant(agent) -> sp.Expr | None:

    xs = sp.symbols(" ".join(agent.state_names) + " _pad")[:agent.n]
    try:
        (g,) = casadi_to_sympy(agent.input_matrix, [list(xs)])
    except NotImplementedError:
        return None
    det = (g * g.T).det(method="berkowitz")
    if sp.count_ops(det) > MAX_OPS:
        return None
    if det.has(sp.sin, sp.cos):  # Fu's trigonometric simplification (cos^2 + sin^2 = 1 and its powers)
        det = sp.fu(det)
    else:
        det = sp.cancel(sp.expand(det))
    return det


def _univariate(f: sp.Expr, v: sp.Symbol, k: int, boxes) -> str | None:
    """A root of ``f`` (a polynomial in coordinate ``k`` only) inside a region's range, described; else None."""
    for root in sp.Poly(f, v).real_roots():
        r = float(root)
        for a, box in boxes.items():
            if box.lower[k] - 1e-12 <= r <= box.upper[k] + 1e-12:
                return (f"the factor {f} vanishes on {v} = {r:.6g}, "
                        f"which crosses the region of agent {a} ({box.describe()})")
    return None


def _affine(f: sp.Expr, xs, boxes) -> str | None:
    """A sign change of the affine ``f`` between two corners of a region, described; else None."""
    used = [k for k, v in enumerate(xs) if f.has(v)]
    fn = sp.lambdify([xs[k] for k in used], f)
    for a, box in boxes.items():
        vals = [(float(fn(*c)), c) for c in itertools.product(*[(box.lower[k], box.upper[k]) for k in used])]
        lo, hi = min(vals), max(vals)
        if lo[0] <= 0.0 <= hi[0]:
            names = ", ".join(str(xs[k]) for k in used)
            return (f"the factor {f} takes {lo[0]:.4g} at ({names}) = {tuple(round(v, 4) for v in lo[1])} and "
                    f"{hi[0]:.4g} at {tuple(round(v, 4) for v in hi[1])}: its zero set crosses the region of agent "
                    f"{a} ({box.describe()})")
    return None


def determinant_zero(agent, boxes: Mapping[str, object]) -> DeterminantCheck | None:
    """The exact decision above for ``agent``'s model over ``boxes`` (agent id -> region); None when the
    determinant cannot be read into sympy or is too large."""
    det = _determinant(agent)
    if det is None:
        return None
    xs = sp.symbols(" ".join(agent.state_names) + " _pad")[:agent.n]
    if det.is_number:
        return DeterminantCheck(bool(det != 0), f"exact: det(g g^T) = {det} (constant)")
    _, factors = sp.factor_list(det)
    undecided = []
    for f, _mult in factors:
        if f.is_number:
            continue
        used = [k for k, v in enumerate(xs) if f.has(v)]
        if not f.is_polynomial(*xs):
            undecided.append(str(f))
            continue
        degree = sp.Poly(f, *xs).total_degree()
        found = (_univariate(f, xs[used[0]], used[0], boxes) if len(used) == 1
                 else _affine(f, xs, boxes) if degree == 1 else "undecided")
        if found == "undecided":
            undecided.append(str(f))
        elif found is not None:
            return DeterminantCheck(False, f"exact: det(g g^T) = {sp.factor(det)}; {found}")
    if undecided:
        return DeterminantCheck(None, f"det(g g^T) = {sp.factor(det)}: the factors {', '.join(undecided)} are "
                                "left to the samples")
    return DeterminantCheck(True, f"exact: det(g g^T) = {sp.factor(det)} has no zero in the regions")

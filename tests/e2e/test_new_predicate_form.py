"""A predicate form that stlgen does not know, written only as a class with the forms' methods (stlgen.stl.forms)
and a row of the reference's table (stlgen.reference.predicates.REFERENCE_FORMS), goes through the whole pipeline:
design, the independent design check, code generation, the compiled run and the verification. This is what
docs/architecture.md promises of a new form: a class, its reference twin and (for the spec's text) its
recognition, and nothing else."""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import sympy as sp
from support.operator_problems import operator_problem, with_formula

from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.laws.kernels import build_laws
from stlgen.reference import predicates as reference_predicates
from stlgen.reference.design_check import check_design
from stlgen.sim.compiled import run_compiled
from stlgen.stl.syntax import Predicate
from stlgen.sympy_bridge import number
from stlgen.verify.verdict import verify


@dataclass(frozen=True)
class Ellipse:
    """``sum_k w_k (x_k - c_k)^2 <= bound``: an axis-aligned ellipse, P = bound - sum_k w_k (x_k - c_k)^2."""

    agent: str
    center: tuple[float, ...]
    weights: tuple[float, ...]
    bound: float

    @property
    def agents(self):
        return (self.agent,)

    def describe(self):
        return f"ellipse(x[{self.agent}], {self.center}, {self.weights}) <= {self.bound:g}"

    def expression(self, states, numbers):
        c = numbers.get("center", ca.DM(self.center))
        bound = numbers.get("bound", self.bound)
        v = states[self.agent] - c
        return bound - ca.dot(ca.DM(self.weights) * v, v)

    def numbers(self):
        return [*self.center, self.bound]

    def number_symbols(self, par, pos, dims_of):
        n = dims_of(self.agent)
        return {"center": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1

    def structure(self):
        return self.weights

    def values(self, signals, what):
        v = signals[self.agent] - np.asarray(self.center)
        return self.bound - (v * v) @ np.asarray(self.weights)

    def check_dimensions(self, dims, where):
        assert len(self.center) == dims[self.agent], where

    def supremum(self):
        return float(self.bound)

    def gradient_bound(self, agent, boxes):
        if agent != self.agent:
            return 0.0
        if boxes is None:
            return None
        lo, hi = boxes[agent]
        far = np.maximum(np.abs(lo - self.center), np.abs(hi - self.center))
        return 2.0 * max(self.weights) * float(np.linalg.norm(far))


def _sympy(form, states):
    x = states[form.agent]
    return number(form.bound) - sp.Add(*[number(w) * (x[k] - number(c)) ** 2
                                          for k, (w, c) in enumerate(zip(form.weights, form.center, strict=True))])


def _value(form, states):
    v = np.asarray(states[form.agent], float) - np.asarray(form.center)
    return form.bound - float(np.sum(np.asarray(form.weights) * v * v))


def _gradient(form, agent, boxes):
    lo, hi = boxes[agent]
    pts = np.array([[a, b] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])])
    return float(np.max(2.0 * np.linalg.norm(np.asarray(form.weights) * (pts - form.center), axis=1)))


ELLIPSE_TWIN = reference_predicates.FormTwin(
    _sympy, _value, lambda f, a: None, _gradient, lambda f: float(f.bound), lambda f: None)


def test_a_form_written_only_as_a_class_and_a_reference_row_is_designed_checked_compiled_and_verified(
        tmp_path, monkeypatch):
    monkeypatch.setitem(reference_predicates.REFERENCE_FORMS, Ellipse, ELLIPSE_TWIN)
    ellipse = Predicate(Ellipse("a", (3.0, 3.0), (1.0, 0.5), 1.0))
    formula = stl.always(1.0, 2.0, ellipse, stl.near("a", "c", 30.0, dimension=2))
    problem = with_formula(operator_problem("G"), "a", formula)
    d = design(problem, analyse(problem))
    # the ellipse's sup (closed form, 1) bounds the conjunction's; 1e-9 is generous for the solver's last digits
    assert d.ok and d.tasks["a"].rho_opt <= 1.0 + 1e-9
    report = check_design(d, samples=801)
    assert report.ok, report.failures
    laws = build_laws(d)
    result = run_compiled(d, build(generate(laws), cache_dir=tmp_path))
    assert result.status == "ok", result.violation
    (tv_a,) = [tv for tv in verify(d, result).tasks if tv.agent == "a"]
    assert tv_a.satisfied and math.isfinite(tv_a.min_robustness)
    # the ellipse's conjunct, read by the exact semantics through the form's own values, is the reference twin's
    # minimum over T_wdw = [1, 2]
    inside = (result.t >= 1.0 - 1e-9) & (result.t <= 2.0 + 1e-9)  # not a tolerance: the window's sample rule
    twin_min = min(_value(ellipse.form, {"a": x}) for x in result.x["a"][inside])
    # the same sums in another order: 1e-12 is generous for values of order 1 (a few ulps)
    assert abs(tv_a.conjuncts[0].min_robustness - twin_min) <= 1e-12

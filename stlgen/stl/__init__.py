"""STL of the paper's fragment (Section 2.1): the syntax tree (:mod:`~stlgen.stl.syntax`), the predicate forms
(:mod:`~stlgen.stl.forms`), the robustness in CasADi (:mod:`~stlgen.stl.robustness`) and the exact semantics of a
sampled trajectory (:mod:`~stlgen.stl.semantics`).

The builders read like the paper: ``stl.always(1, 2, stl.ball("1", [0, 2], 7.0), stl.near("1", "2", 26.75))``.
"""
from stlgen.stl.forms import Ball, General, Linear, PredicateForm, Relative
from stlgen.stl.robustness import form_of, guarded_norm, literal_expression
from stlgen.stl.syntax import (
    TRUE,
    Always,
    Conjunction,
    Eventually,
    EventuallyAlways,
    Formula,
    Literal,
    Negation,
    Predicate,
    Top,
    always,
    ball,
    conjunction,
    eventually,
    eventually_always,
    linear,
    near,
    negate,
    predicate,
    window,
)

__all__ = [
    "TRUE", "Always", "Ball", "Conjunction", "Eventually", "EventuallyAlways", "Formula", "General", "Linear",
    "Literal", "Negation", "Predicate", "PredicateForm", "Relative", "Top", "always", "ball", "conjunction",
    "eventually", "eventually_always", "form_of", "guarded_norm", "linear", "literal_expression", "near", "negate",
    "predicate", "window",
]

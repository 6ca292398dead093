"""The design stage (Sections 3 and 4 of the paper): observer funnels rho_r^i and error bounds delta_r
(:mod:`~stlgen.design.observer`), tightenings rho^t (:mod:`~stlgen.design.tightening`), control funnels gamma and
Gamma = gamma - rho^t (:mod:`~stlgen.design.task`, :mod:`~stlgen.design.funnel_tuning`) and the checks of
Assumptions 1 and 5-9 (:mod:`~stlgen.design.checks`), assembled by :func:`design`."""
from stlgen.design.assembly import Design, design

__all__ = ["Design", "design"]

"""The numbers of the designed funnels as kernel parameters: one kernel serves every agent of a structure, each agent's
rho_r^i, gamma_j, rho^max and tightening numbers go in as a parameter row (packed here, unpacked by the kernels in
the same order)."""
from __future__ import annotations

import numpy as np

from stlgen.design.assembly import Design
from stlgen.stl.robustness import literal_numbers


def observer_parameters(design: Design, i: str) -> np.ndarray:
    """(rho0, rho_inf, decay) per estimated agent r, in N_i^{k-hop} order."""
    vals = []
    for r in design.analysis.estimates[i]:
        f = design.observer_funnels[(i, r)]
        vals += [f.rho0, f.rho_inf, f.decay]
    return np.array(vals, dtype=float)


def task_parameters(design: Design, i: str) -> np.ndarray:
    """Numbers of agent i's task kernel: rho_max, eta; per conjunct its predicate numbers, (gamma0, gamma_inf,
    decay), its tightening radius and weights; per estimated agent its error-bound coefficients."""
    td = design.tasks[i]
    task = design.problem.required_task(i)
    vals = [td.rho_max, td.smoothness]
    for lit, cd in zip(task.formula.body.literals, td.conjuncts, strict=True):
        vals += literal_numbers(lit)
        vals += [cd.funnel.gamma0, cd.funnel.gamma_inf, cd.funnel.decay]
        if cd.tightening.kind != "none":
            if cd.tightening.kind.startswith("radius"):
                vals.append(cd.tightening.radius)
            vals += [w for _a, w in cd.tightening.weights]
    for r in design.analysis.estimated_in_task[i]:
        b = design.error_bounds[r]
        vals += [b.scale, b.quadratic, b.linear, b.constant, b.decay]
    return np.array(vals, dtype=float)

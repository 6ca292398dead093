"""Disturbances at the bound, as families of plain data: the worst admissible w_i of Assumption 1 (iii), to verify
the theorem's guarantee (Theorem 1 holds for every continuous w with |w_i,k| <= bound, not only for random draws).

Each member of a family is a :class:`stlgen.problem.problem.Disturbance` the simulator already understands; its ``name``
says what it is, and ``stlgen simulate`` replays it from a spec with the same ``disturbance`` entry
(:func:`member_spec`). The families:

- ``constant``: w constant at a corner of the box |w_k| <= bound (a ``table`` with one knot): the orthant patterns
  shared by every agent (each agent takes the first n_i signs), plus sign patterns over all components drawn
  with SplitMix64 (every pattern when there are at most ``samples`` of them);
- ``bang_bang``: w_k = bound sign(sin(2 pi f t + phase_k)) at several rates f (in phase, and in quadrature so the
  direction tours the corners) -- the limit of continuous disturbances, at the bound at all times;
- ``sinusoid``: the ``sinusoidal`` kind, bound sin(2 pi f t + k), for f from slow to the step's Nyquist rate
  1/(2 dt);
- ``gradient``: for each task psi_j and each sense, w_a(t) = -+ bound sign(d rho^{psi_j}/d x_a) for every agent
  a of the task, the smooth robustness (Section 2.1) with true states evaluated on the undisturbed ("nominal")
  closed-loop trajectory at knots every ``hold`` seconds (a ``table``, continuous): ``down`` pushes the task to
  the lower edge of its funnel, ``up`` to the upper edge (a disturbance that helps too much also leaves the
  funnel, eq. (prescribed performance)). :func:`stlgen.montecarlo.worst_case.run_worst_case` then recomputes each of
  them along the trajectory it produced (``pass 2``, ...), a fixed-point step towards the feedback disturbance
  w(x, t) = -+ bound sign(d rho/d x (x(t))), which itself would need the state in the simulator's disturbance call
  and is not offered.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from stlgen.problem.disturbance import Disturbance
from stlgen.problem.problem import Problem
from stlgen.rng import uniform_draw
from stlgen.stl.robustness import literal_expression, smooth_min_sx

__all__ = ["FAMILIES", "Member", "constant_family", "bang_bang_family", "sinusoid_family", "gradient_family",
           "gradient_member", "worst_case_members", "member_spec"]

FAMILIES = ("constant", "bang_bang", "sinusoid", "gradient")
#: switching rates (Hz) of the bang-bang family
BANG_BANG_RATES = (0.5, 2.0, 10.0, 50.0)
#: sinusoid frequencies (Hz) below Nyquist; the Nyquist rate 1/(2 dt) of the step is always added
SINUSOID_RATES = (0.2, 2.0, 20.0, 200.0, 2000.0)


@dataclass(frozen=True)
class Member:
    """One disturbance of a family."""

    family: str
    name: str
    disturbance: Disturbance
    task: str | None = None    # gradient members: the task's agent, the sense and the pass
    sense: str | None = None
    stage: int = 1


def _bound(problem: Problem, bound: float | None) -> float:
    b = problem.disturbance.bound if bound is None else float(bound)
    if not (b > 0 and math.isfinite(b)):
        raise ValueError(f"the disturbance bound is {b!r}: give a bound > 0 (the spec's disturbance has none)")
    return b


def _signs_text(signs) -> str:
    return "".join("+" if s > 0 else "-" for s in signs)


def constant_family(problem: Problem, bound: float | None = None, samples: int = 28, seed: int = 0) -> list[Member]:
    """Constants at the corners of the box: the shared orthants, then ``samples`` sign patterns over all
    components (all of them if there are at most ``samples``), without repeats."""
    b = _bound(problem, bound)
    dims = [a.n for a in problem.agents]
    n_w = sum(dims)
    patterns: list[tuple[int, ...]] = []
    n_max = max(dims)
    for code in range(2 ** n_max):
        own = [1 if (code >> k) & 1 == 0 else -1 for k in range(n_max)]
        patterns.append(tuple(s for n in dims for s in own[:n]))
    if 2 ** n_w <= samples:
        joint = [tuple(1 if (code >> k) & 1 == 0 else -1 for k in range(n_w)) for code in range(2 ** n_w)]
    else:
        joint = [tuple(1 if v >= 0 else -1 for v in uniform_draw(seed, h, n_w, 1.0)) for h in range(samples)]
    for p in joint:
        if p not in patterns:
            patterns.append(p)
    return [Member("constant", f"constant[{_signs_text(p)}]",
                   Disturbance("table", b, hold=1.0, values=(tuple(b * s for s in p),))) for p in patterns]


def _square_wave(problem: Problem, b: float, rate: float, quadrature: bool) -> Disturbance:
    t = ca.SX.sym("t")
    expressions, k = {}, 0
    for a in problem.agents:
        comps = []
        for _c in range(a.n):
            phase = 0.5 * math.pi * k if quadrature else 0.0
            comps.append(b * ca.sign(ca.sin(2 * math.pi * rate * t + phase)))
            k += 1
        expressions[a.id] = ca.Function(f"w_bang_{k}", [t], [ca.vertcat(*comps)], ["t"], ["w"])
    return Disturbance("expression", b, expressions=expressions)


def bang_bang_family(problem: Problem, bound: float | None = None, rates=BANG_BANG_RATES) -> list[Member]:
    """Square waves at the bound: every component switching in phase, and in quadrature (phase k pi/2)."""
    b = _bound(problem, bound)
    return [Member("bang_bang", f"bang_bang[{rate:g} Hz, {'quadrature' if q else 'in phase'}]",
                   _square_wave(problem, b, rate, q)) for rate in rates for q in (False, True)]


def sinusoid_family(problem: Problem, bound: float | None = None, dt: float | None = None,
                    rates=SINUSOID_RATES) -> list[Member]:
    """bound sin(2 pi f t + k) for the slow-to-fast ``rates`` below the Nyquist rate of the step, and at it."""
    b = _bound(problem, bound)
    nyquist = 1.0 / (2.0 * (problem.simulation.dt if dt is None else dt))
    freqs = [f for f in rates if f < nyquist] + [nyquist]
    return [Member("sinusoid", f"sinusoid[{f:g} Hz{', Nyquist' if f == nyquist else ''}]",
                   Disturbance("sinusoidal", b, frequency=2 * math.pi * f)) for f in freqs]


def _task_gradient(problem: Problem, design, agent: str) -> tuple[tuple[str, ...], ca.Function]:
    """(agents of the task, x_agents -> d rho^psi / d x for each) with the smooth minimum of the design."""
    task = problem.required_task(agent)
    agents = tuple(a.id for a in problem.agents if a.id in task.formula.body.agents)
    states = {a: ca.SX.sym(f"x{k}", problem.agent(a).n) for k, a in enumerate(agents)}
    rho = smooth_min_sx(ca.vertcat(*[literal_expression(lit, states) for lit in task.formula.body.literals]),
                        float(design.tasks[agent].smoothness))
    xs = [states[a] for a in agents]
    return agents, ca.Function("grad", xs, [ca.gradient(rho, x) for x in xs])


def _gradient_signs(problem: Problem, design, task_agent: str, t: np.ndarray, x, knots: np.ndarray) -> np.ndarray:
    """sign(d rho^{psi_j} / d x) at the knots along the trajectory (t, x), all components (agent order); 0 for
    agents outside the task."""
    agents, grad = _task_gradient(problem, design, task_agent)
    offsets, pos = {}, 0
    for agent in problem.agents:
        offsets[agent.id] = pos
        pos += agent.n
    traj = {a: np.column_stack([np.interp(knots, t, x[a][:, c]) for c in range(problem.agent(a).n)])
            for a in agents}
    signs = np.zeros((knots.size, pos))
    for h in range(knots.size):
        g = grad(*[traj[a][h] for a in agents])
        g = g if isinstance(g, (list, tuple)) else [g]
        for a, ga in zip(agents, g, strict=True):
            signs[h, offsets[a]:offsets[a] + problem.agent(a).n] = np.sign(np.array(ga, dtype=float).ravel())
    return signs


def gradient_member(problem: Problem, design, task_agent: str, sense: str, run, bound: float | None = None,
                    hold: float = 0.01, stage: int = 1) -> Member:
    """w = -+ bound sign(d rho^{psi_j} / d x) along the trajectory of ``run`` (``sense`` ``down``: -, ``up``: +).
    ``stage`` > 1 marks a member recomputed along the trajectory that the previous stage's member produced."""
    b = _bound(problem, bound)
    knots = np.arange(int(math.ceil(run.t[-1] / hold)) + 1) * hold
    factor = {"down": -1.0, "up": 1.0}[sense]
    signs = _gradient_signs(problem, design, task_agent, run.t, run.x, knots)
    values = tuple(tuple(float(v) for v in row) for row in factor * b * signs)
    suffix = f", pass {stage}" if stage > 1 else ""
    return Member("gradient", f"gradient[task {task_agent}, {sense}{suffix}]",
                  Disturbance("table", b, hold=hold, values=values), task_agent, sense, stage)


def gradient_family(problem: Problem, design, nominal, bound: float | None = None,
                    hold: float = 0.01) -> list[Member]:
    """Along -+ sign(d rho^{psi_j} / d x) on the ``nominal`` (undisturbed) run, for every task, both senses."""
    return [gradient_member(problem, design, task.agent, sense, nominal, bound, hold)
            for task in problem.tasks for sense in ("down", "up")]


def worst_case_members(problem: Problem, design, nominal, families=FAMILIES, bound: float | None = None,
                       dt: float | None = None) -> list[Member]:
    """Every member of the named ``families`` (default: all of :data:`FAMILIES`)."""
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown disturbance family {unknown[0]!r} (families: {', '.join(FAMILIES)})")
    out: list[Member] = []
    for f in families:
        if f == "constant":
            out += constant_family(problem, bound)
        elif f == "bang_bang":
            out += bang_bang_family(problem, bound)
        elif f == "sinusoid":
            out += sinusoid_family(problem, bound, dt)
        else:
            out += gradient_family(problem, design, nominal, bound)
    return out


def member_spec(member: Member, problem: Problem) -> dict | None:
    """The spec's ``disturbance`` entry that replays ``member`` (None for the bang-bang members, whose sign()
    the spec's expression grammar does not offer)."""
    d = member.disturbance
    if d.kind == "sinusoidal":
        return {"kind": "sinusoidal", "bound": d.bound, "frequency": d.frequency}
    if d.kind == "table":
        values, pos = {}, 0
        for a in problem.agents:
            values[a.id] = [list(row[pos:pos + a.n]) for row in d.values]
            pos += a.n
        return {"kind": "table", "bound": d.bound, "hold": d.hold, "values": values}
    return None

"""The problem: agents with dynamics (eq. (agent's dynamic)), communication graph G_C, one STL task per agent,
disturbances, simulation settings and design options. Plain immutable values; built by the Python API or by
:mod:`stlgen.spec` from a YAML file.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca

from .errors import SpecError
from .stl import Formula


@dataclass(frozen=True, eq=False)
class Agent:
    """Agent i: x_i' = f_i(x_i) + g_i(x_i) u_i + w_i (eq. (agent's dynamic)).

    ``drift`` is a CasADi function x_i -> f_i(x_i) (n_i x 1) and ``input_matrix`` x_i -> g_i(x_i) (n_i x m_i).
    ``model`` names the dynamics; agents with the same model share the same drift and input matrix.
    ``controller``: ``gradient`` (eq. (agent's input), u = -g^T sum ...) or ``remark`` (the remark after the proof
    of Theorem 1, for square symmetric g of known sign: u = -s sum ...; see :mod:`stlgen.remark`).
    """

    id: str
    state_names: tuple[str, ...]
    input_size: int
    drift: ca.Function
    input_matrix: ca.Function
    initial_state: tuple[float, ...]
    model: str = ""
    controller: str = "gradient"

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return self.input_size


def make_agent(
    id: object,
    f: "ca.SX | Sequence",
    g: "ca.SX | Sequence",
    x: ca.SX,
    initial_state: Sequence[float],
    state_names: Sequence[str] | None = None,
    model: str = "",
    controller: str = "gradient",
) -> Agent:
    """Build an :class:`Agent` from CasADi expressions f(x), g(x) of the state symbol ``x`` (n x 1)."""
    aid = str(id)
    n = x.shape[0]
    f_expr = ca.SX(ca.vertcat(*f)) if isinstance(f, (list, tuple)) else ca.SX(f)
    g_expr = ca.SX(g) if not isinstance(g, (list, tuple)) else ca.SX(ca.vertcat(*[ca.horzcat(*row) for row in g]))
    if f_expr.shape != (n, 1):
        raise SpecError(f"agent {aid}: drift f has shape {f_expr.shape}, expected ({n}, 1)")
    if g_expr.shape[0] != n:
        raise SpecError(f"agent {aid}: input matrix g has {g_expr.shape[0]} rows, expected {n}")
    free = set(ca.symvar(ca.vertcat(f_expr, ca.vec(g_expr))))
    allowed = set(ca.symvar(x))
    if not free <= allowed:
        extra = sorted(str(s) for s in free - allowed)
        raise SpecError(f"agent {aid}: dynamics use symbols that are not its state: {', '.join(extra)}")
    names = tuple(state_names) if state_names is not None else tuple(f"x{k}" for k in range(n))
    if len(names) != n:
        raise SpecError(f"agent {aid}: {len(names)} state names for a state of dimension {n}")
    x0 = tuple(float(v) for v in initial_state)
    if len(x0) != n:
        raise SpecError(f"agent {aid}: initial state has {len(x0)} components, the state has {n}")
    if not all(math.isfinite(v) for v in x0):
        raise SpecError(f"agent {aid}: initial state is not finite")
    return Agent(
        id=aid,
        state_names=names,
        input_size=int(g_expr.shape[1]),
        drift=ca.Function("drift", [x], [f_expr], ["x"], ["f"]),
        input_matrix=ca.Function("input_matrix", [x], [g_expr], ["x"], ["g"]),
        initial_state=x0,
        model=model,
        controller=controller,
    )


@dataclass(frozen=True)
class Task:
    """phi_i: the STL task of one agent, with the text it was written as."""

    agent: str
    formula: Formula
    text: str = ""


DISTURBANCE_KINDS = ("none", "uniform", "sinusoidal", "expression", "uniform_interpolated", "table")


@dataclass(frozen=True, eq=False)
class Disturbance:
    """w_i(t) (Assumption 1 (iii): continuous in the paper, bounded).

    - ``uniform``: each component drawn uniformly in [-bound, bound] from a counter-based generator
      (SplitMix64 of (seed, step, agent, component)), held constant over each hold interval. With
      ``hold = None`` the hold interval is one integration step, so the draws depend on dt; give ``hold`` for
      draws independent of dt.
    - ``sinusoidal``: bound * sin(frequency * t + phase_k) with phase_k = k (component index k over all agents).
    - ``expression``: per agent a CasADi function t -> w_i (n_i x 1).
    - ``uniform_interpolated``: the ``uniform`` draws at knots t = h * hold (h = 0, 1, ...), linearly interpolated
      in t between knots: continuous and bounded, as Assumption 1 (iii) states (``hold`` required).
    - ``table``: given knot values (``values[h]``, one entry per component over all agents in agent order) at
      t = h * hold, linearly interpolated and held after the last knot; every |value| <= bound (used by
      :mod:`stlgen.adversarial` for disturbances along a task's gradient).
    """

    kind: str = "none"
    bound: float = 0.0
    seed: int = 0
    hold: float | None = None
    frequency: float = 1.0
    expressions: Mapping[str, ca.Function] = field(default_factory=dict)
    values: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise SpecError(f"disturbance kind {self.kind!r} is not one of {', '.join(DISTURBANCE_KINDS)}")
        if self.kind in ("uniform_interpolated", "table") and self.hold is None:
            raise SpecError(f"disturbance kind {self.kind!r} needs a knot spacing 'hold' > 0")
        if self.kind == "table":
            _check_table(self.values, self.bound)
        if not (self.bound >= 0 and math.isfinite(self.bound)):
            raise SpecError(f"disturbance bound {self.bound!r} must be a finite number >= 0")
        if self.hold is not None and not self.hold > 0:
            raise SpecError(f"disturbance hold interval {self.hold!r} must be > 0")
        if not 0 <= self.seed < 2**63:
            raise SpecError(f"disturbance seed {self.seed!r} must be in [0, 2^63)")


def _check_table(values, bound: float) -> None:
    """Knot values of a ``table`` disturbance: at least one knot, equal lengths, finite, within the bound."""
    if not values:
        raise SpecError("disturbance kind 'table' needs at least one knot in 'values'")
    for h, row in enumerate(values):
        if len(row) != len(values[0]):
            raise SpecError(f"disturbance table: knot {h} has {len(row)} entries, knot 0 has {len(values[0])}")
        for k, v in enumerate(row):
            if not (math.isfinite(v) and abs(v) <= bound):
                raise SpecError(f"disturbance table: knot {h} entry {k} = {v!r} is not within the bound {bound:g}")


INTEGRATORS = ("rk4", "rk2", "euler")


@dataclass(frozen=True)
class SimulationSettings:
    t_end: float = 2.5
    dt: float = 1e-4
    save_every: int = 10
    method: str = "rk4"

    def __post_init__(self) -> None:
        if not (self.t_end > 0 and math.isfinite(self.t_end)):
            raise SpecError(f"simulation t_end {self.t_end!r} must be > 0")
        if not (self.dt > 0 and self.dt <= self.t_end):
            raise SpecError(f"simulation dt {self.dt!r} must be in (0, t_end]")
        if self.save_every < 1:
            raise SpecError(f"simulation save_every {self.save_every!r} must be >= 1")
        if self.method not in INTEGRATORS:
            raise SpecError(f"integrator {self.method!r} is not one of {', '.join(INTEGRATORS)}")

    @property
    def steps(self) -> int:
        return int(round(self.t_end / self.dt))


@dataclass(frozen=True)
class ObserverOptions:
    """Observer prescribed performance rho_r^i(t) = (rho0 - rho_inf) exp(-decay t) + rho_inf (Section 2.5).

    ``decay`` and ``floor`` (= rho_inf) are common to all estimators of the same agent r; rho0 is chosen per
    estimator from the initial estimates, ``rho0 = (1 + margin) max_c |xi_{r,c}^i(0)| + floor``
    (Assumption 9, second half), unless given. ``gain`` picks J(e): ``"derivative"`` (default) is
    d eps / d e = 2 / (1 - e^2), which the Lyapunov argument of the observer needs; ``"printed"`` is the text's
    ln(2 / (1 - e^2)) after eq. (observer dynamics), kept as an option: with coupled estimators it gives an indefinite
    cross term near |e| -> 1 (docs/design-rules.md).
    ``funnel`` replaces the exponential by any prescribed performance function t -> rho(t) (Definition 1: C^1,
    positive, bounded, bounded derivative; checked on the horizon), the same for every estimator of that agent;
    it must start above the initial consensus errors (Assumption 9), there is no automatic rho0 then.
    """

    decay: float = 10.0
    floor: float = 0.03
    margin: float = 0.1
    gain: str = "derivative"
    rho0: float | None = None
    funnel: "ca.Function | None" = None

    def __post_init__(self) -> None:
        if self.funnel is not None:
            f = self.funnel
            if not isinstance(f, ca.Function) or f.n_in() != 1 or f.n_out() != 1 or f.nnz_in(0) != 1 \
                    or f.nnz_out(0) != 1:
                raise SpecError("observer funnel must be a CasADi function t -> rho(t), one scalar in, one scalar out")
        if self.gain not in ("printed", "derivative"):
            raise SpecError(f"observer gain {self.gain!r} must be 'printed' or 'derivative'")
        if not self.decay >= 0:
            raise SpecError(f"observer decay {self.decay!r} must be >= 0")
        if not self.floor > 0:
            raise SpecError(f"observer floor {self.floor!r} must be > 0")
        if not self.margin > 0:
            raise SpecError(f"observer margin {self.margin!r} must be > 0")


@dataclass(frozen=True)
class ConjunctFunnel:
    """Explicit control-funnel parameters of one conjunct: gamma(t) = (gamma0 - gamma_inf) e^{-decay t} + gamma_inf.
    ``None`` means "auto-tune"."""

    gamma0: float | None = None
    gamma_inf: float | None = None
    decay: float | None = None


@dataclass(frozen=True)
class TaskDesign:
    """Explicit design choices for one agent's task; ``None`` fields are auto-tuned (Lindemann & Dimarogonas)."""

    rho_max: float | None = None
    t_star: float | None = None
    margin: float | None = None
    conjuncts: tuple[ConjunctFunnel, ...] = ()


@dataclass(frozen=True)
class DesignOptions:
    """Options of the design stage (:mod:`stlgen.design`).

    ``smoothness`` is eta of the smooth min; ``None`` (default) derives it per task so that ln(p)/eta takes at most
    a tenth of rho^max (:func:`stlgen.task_design.smoothness_for`). ``rho_max_fraction`` places rho^max at that
    fraction of rho^opt (raised toward rho^opt if the initial robustness lies above it). ``margin_fraction`` sets r
    as a fraction of rho^max - max rho^t over the window. ``initial_slack`` is the head room of Gamma(0) over the
    distance of the initial robustness from rho^max. ``observer_scope``: ``"task"`` (default) runs the k-hop PPSO
    only for the agents some task estimates (with all their k-hop estimators, which the consensus couples);
    ``"all"`` runs an estimator for every k-hop neighbour, as the paper states it. Both give the same estimates of
    the agents tasks use.
    """

    smoothness: float | None = None
    observer: ObserverOptions = ObserverOptions()
    observers: Mapping[str, ObserverOptions] = field(default_factory=dict)
    rho_max_fraction: float = 0.8
    margin_fraction: float = 0.25
    initial_slack: float = 1.0
    tasks: Mapping[str, TaskDesign] = field(default_factory=dict)
    observer_scope: str = "task"

    def __post_init__(self) -> None:
        if self.smoothness is not None and not self.smoothness > 0:
            raise SpecError(f"smoothness eta {self.smoothness!r} must be > 0")
        if not 0 < self.rho_max_fraction < 1:
            raise SpecError(f"rho_max_fraction {self.rho_max_fraction!r} must be in (0, 1)")
        if not 0 < self.margin_fraction < 1:
            raise SpecError(f"margin_fraction {self.margin_fraction!r} must be in (0, 1)")
        if not self.initial_slack > 0:
            raise SpecError(f"initial_slack {self.initial_slack!r} must be > 0")
        if self.observer_scope not in ("task", "all"):
            raise SpecError(f"observer_scope {self.observer_scope!r} must be 'task' or 'all'")

    def observer_for(self, estimated: str) -> ObserverOptions:
        return self.observers.get(estimated, self.observer)


@dataclass(frozen=True, eq=False)
class Problem:
    """The whole problem description: what a user writes (Python API or YAML spec)."""

    name: str
    agents: tuple[Agent, ...]
    communication: tuple[tuple[str, str], ...]
    tasks: tuple[Task, ...]
    disturbance: Disturbance = Disturbance()
    simulation: SimulationSettings = SimulationSettings()
    design: DesignOptions = DesignOptions()
    initial_estimates: Mapping[tuple[str, str], tuple[float, ...]] = field(default_factory=dict)
    default_estimate: str = "own"
    source: str | None = None
    #: tasks whose formula is only ``true`` (eq. (definition of non temporal formula)): trivially satisfied, no
    #: funnel and no controller term; moved here from ``tasks`` on construction, so the analysis and the design
    #: never see them (the design report and the verification list them)
    trivial_tasks: tuple[Task, ...] = ()

    def __post_init__(self) -> None:
        if any(t.formula.body.trivial for t in self.tasks):
            object.__setattr__(self, "trivial_tasks",
                               tuple(self.trivial_tasks) + tuple(t for t in self.tasks if t.formula.body.trivial))
            object.__setattr__(self, "tasks", tuple(t for t in self.tasks if not t.formula.body.trivial))
        validate_problem(self)

    @functools.cached_property
    def agent_ids(self) -> tuple[str, ...]:
        return tuple(a.id for a in self.agents)

    @functools.cached_property
    def _by_id(self) -> dict[str, Agent]:
        return {a.id: a for a in self.agents}

    @functools.cached_property
    def _task_by_agent(self) -> dict[str, Task]:
        return {t.agent: t for t in self.tasks}

    @functools.cached_property
    def agent_index(self) -> dict[str, int]:
        """Position of each agent in spec order."""
        return {a.id: k for k, a in enumerate(self.agents)}

    def agent(self, agent_id: str) -> Agent:
        return self._by_id[agent_id]

    def task_of(self, agent_id: str) -> Task | None:
        return self._task_by_agent.get(agent_id)

    def required_task(self, agent_id: str) -> Task:
        """The task of an agent that must have one (a tasked agent of the design); an error naming it if not."""
        task = self._task_by_agent.get(agent_id)
        if task is None:
            raise ValueError(f"agent {agent_id!r} has no task")
        return task

    def initial_estimate(self, estimator: str, estimated: str) -> tuple[float, ...]:
        """x_hat_r^i(0): given explicitly, or the estimator's own initial state ("own"), or zero ("zero")."""
        if (estimator, estimated) in self.initial_estimates:
            return self.initial_estimates[(estimator, estimated)]
        n = self.agent(estimated).n
        if self.default_estimate == "zero":
            return (0.0,) * n
        own = self.agent(estimator).initial_state
        if len(own) != n:
            return (0.0,) * n
        return own


def validate_problem(p: Problem) -> None:
    """Structural checks that need no graph analysis; every message names the offending item."""
    if not p.agents:
        raise SpecError("the problem has no agents")
    ids: dict[str, Agent] = {}
    for a in p.agents:
        if a.id in ids:
            raise SpecError(f"duplicate agent id {a.id!r}")
        if not a.id:
            raise SpecError("an agent has an empty id")
        ids[a.id] = a
    seen_edges: set[frozenset] = set()
    for (u, v) in p.communication:
        for end in (u, v):
            if end not in ids:
                raise SpecError(f"communication edge ({u}, {v}) names agent {end!r}, which does not exist")
        if u == v:
            raise SpecError(f"communication edge ({u}, {v}) is a self-edge")
        key = frozenset((u, v))
        if key in seen_edges:
            raise SpecError(f"communication edge ({u}, {v}) is listed twice")
        seen_edges.add(key)
    tasked: set[str] = set()
    for t in p.tasks:
        if t.agent not in ids:
            raise SpecError(f"task {t.text or t.formula.text!r} is assigned to agent {t.agent!r}, which does not exist")
        if t.agent in tasked:
            raise SpecError(f"agent {t.agent} has more than one task")
        tasked.add(t.agent)
        for lit in t.formula.body.literals:
            for other in lit.agents:
                if other not in ids:
                    raise SpecError(f"task of agent {t.agent}: predicate {lit.text!r} uses unknown agent {other!r}")
            check_literal_dimensions(lit, ids, t.agent)
        if t.agent not in t.formula.body.agents:
            raise SpecError(
                f"task of agent {t.agent}: no predicate uses x[{t.agent}]; a task must depend on its own agent's state"
                " (Assumption 7 (i))"
            )
    for t in p.trivial_tasks:
        if t.agent not in ids or t.agent in tasked:
            raise SpecError(f"trivially true task {t.text or t.formula.text!r} of agent {t.agent!r}: "
                            + ("the agent does not exist" if t.agent not in ids else "the agent has another task"))
        tasked.add(t.agent)
    for (i, r), est in p.initial_estimates.items():
        if i not in ids or r not in ids:
            raise SpecError(f"initial estimate ({i}, {r}) names an unknown agent")
        if len(est) != ids[r].n:
            raise SpecError(f"initial estimate of agent {r} by agent {i} has {len(est)} components, "
                            f"expected {ids[r].n}")
    if p.default_estimate not in ("own", "zero"):
        raise SpecError(f"default_estimate {p.default_estimate!r} must be 'own' or 'zero'")
    for aid in p.disturbance.expressions:
        if aid not in ids:
            raise SpecError(f"disturbance expression for unknown agent {aid!r}")
    if any(a.controller != "gradient" for a in p.agents):
        from .remark import check_controllers  # the remark's hypothesis (square, symmetric, definite g_i)

        check_controllers(p)
    n_w = sum(a.n for a in p.agents)
    if p.disturbance.kind == "table" and len(p.disturbance.values[0]) != n_w:
        raise SpecError(f"disturbance table: knots have {len(p.disturbance.values[0])} entries, the agents' states "
                        f"have {n_w} components in all")


def check_literal_dimensions(lit, ids: Mapping[str, Agent], owner: str) -> None:
    from .stl import Ball, Linear, Negation, Relative, form_of

    form = form_of(lit)
    where = f"task of agent {owner}: predicate {lit.text!r}"
    if isinstance(form, Ball):
        if len(form.center) != ids[form.agent].n:
            raise SpecError(f"{where}: centre has {len(form.center)} components, "
                            f"x[{form.agent}] has {ids[form.agent].n}")
    elif isinstance(form, Relative):
        na, no = ids[form.agent].n, ids[form.other].n
        if na != no:
            raise SpecError(f"{where}: x[{form.agent}] has dimension {na}, x[{form.other}] has {no}")
        if len(form.offset) != na:
            raise SpecError(f"{where}: offset has {len(form.offset)} components, expected {na}")
    elif isinstance(form, Linear):
        for agent, coef in form.coefficients:
            if len(coef) != ids[agent].n:
                raise SpecError(f"{where}: coefficients of x[{agent}] have {len(coef)} components, "
                                f"expected {ids[agent].n}")
    del Negation

"""A-priori step-size guard: how small a fixed step must be for the narrowest funnel the design prescribes.

The closed loop is stiff where a funnel is narrow. Linearised about the centre of a control funnel (Section 3), the
normalized error e^psi of the task of agent a obeys

    de/dt ~ - sum_i ||g_i(x_i)^T d rho^psi/dx_i||^2 (J^2 + eps J')(e) / Gamma_psi(t)^2 (e - e_c),

(eqs. (agent's input) and (inequality on robustness ...); i runs over the agents that receive the task's term), so
its stiffness grows as 1/Gamma_psi^2 while tuning narrows Gamma_psi to Gamma_psi(inf). At the centre
e_c = -1/2, where eps = 0, (J eps)' = J^2 = 16. The observer (eq. (observer dynamics)) linearised at e = 0 on its
narrowest funnel rho_r^i has stiffness lambda_max(M_r) (J eps)'(0) / rho^2 (4 for the derivative gain).

The guard takes, per task, the largest gradient gain along the ascent path from the initial states to the level
rho^psi = rho^max (the region the controller drives the states through), Gamma_psi at its minimum over the horizon,
couples tasks that drive a common agent (Gershgorin bound on the Gram matrix of the stacked terms), adds the
observers on their narrowest funnel and the closed-loop Jacobian at t = 0, and compares the largest stiffness with
the step's stability interval on the negative real axis. It is an estimate at the funnels' centres: excursions
towards a funnel's edge raise (J eps)' (x 2.1 at |e - e_c| = 0.2), which only a simulation sees
(:mod:`stlgen.verify.certify`; the same bounds along a run and the warnings before one are in
:mod:`stlgen.verify.run_guard`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from stlgen.design.assembly import Design
from stlgen.laws.closed_loop import check_step_size
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import task_roles
from stlgen.stl.robustness import literal_expression, literal_numbers, literal_shape, numbers_symbols, smooth_min_sx

#: h |lambda| on the negative real axis up to which |R(h lambda)| <= 1 (classic RK4; Euler and Heun/midpoint: 2)
REAL_AXIS = {"rk4": 2.785293563405282, "rk2": 2.0, "euler": 2.0}
#: (J eps)'(e) at the control funnel's centre e = -1/2 (J = -1/(e(1+e)) = 4, eps = 0)
TASK_CENTRE_SLOPE = 16.0
#: (J eps)'(0) of the observer: J(0)^2 = 4 for the derivative gain 2/(1-e^2), 2 ln 2 for the printed ln(2/(1-e^2))
OBSERVER_CENTRE_SLOPE = {"derivative": 4.0, "printed": 2.0 * math.log(2.0)}


@dataclass(frozen=True)
class StiffnessBound:
    """One source of stiffness: a control funnel, an observer funnel, or the closed-loop Jacobian at t = 0."""

    kind: str                 # "task" | "observer" | "jacobian_t0"
    agent: str | None         # task owner, or the estimated agent r of an observer
    stiffness: float          # 1/s
    limit: float              # largest stable fixed step for it (s)
    time: float | None        # where the funnel is narrowest
    width: float | None       # Gamma_psi or rho at that time
    gain: float | None        # gradient gain (task, coupled) or lambda_max(M_r) (observer)
    reason: str

    def as_dict(self) -> dict:
        return {"kind": self.kind, "agent": self.agent, "stiffness": _num(self.stiffness), "limit": _num(self.limit),
                "time": self.time, "width": self.width, "gain": self.gain, "reason": self.reason}


@dataclass(frozen=True)
class StepSizeGuard:
    dt: float
    method: str
    bounds: tuple[StiffnessBound, ...]

    @property
    def limit(self) -> float:
        return min((b.limit for b in self.bounds), default=math.inf)

    @property
    def binding(self) -> StiffnessBound | None:
        return min(self.bounds, key=lambda b: b.limit) if self.bounds else None

    @property
    def ok(self) -> bool:
        return self.dt <= self.limit

    @property
    def suggested_dt(self) -> float:
        """The largest 1-2-5 number at or below the limit, and never above the requested dt."""
        return min(self.dt, nice_floor(self.limit))

    def message(self) -> str:
        b = self.binding
        if b is None:
            return f"dt = {self.dt:g}: no stiffness found"
        head = (f"dt = {self.dt:g} {'is within' if self.ok else 'exceeds'} the a-priori {self.method} stability "
                f"bound {self.limit:.3g} s")
        return f"{head} ({b.reason}); suggested dt <= {self.suggested_dt:g}"

    def as_dict(self) -> dict:
        return {"dt": self.dt, "method": self.method, "limit": _num(self.limit), "ok": bool(self.ok),
                "suggested_dt": _num(self.suggested_dt), "message": self.message(),
                "binding": self.binding.as_dict() if self.binding else None,
                "bounds": [b.as_dict() for b in sorted(self.bounds, key=lambda b: b.limit)]}


def _num(v):
    return float(v) if math.isfinite(v) else None


def nice_floor(value: float) -> float:
    """Largest number of the form {1, 2, 5} x 10^k not above ``value`` (inf stays inf)."""
    if not math.isfinite(value):
        return value
    k = math.floor(math.log10(value))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**k <= value * (1 + 1e-12):
            return float(f"{m * 10.0**k:.12g}")
    return float(f"{10.0 ** (k - 1) * 5:.12g}")


def gain_function(design: Design, owner: str) -> ca.Function:
    """(x of the driven agents, x of the estimated ones, the literals' numbers) -> (rho^psi, its gradient in the
    driven agents' states, ||g_i^T d rho^psi/dx_i||^2 per driven agent i); one function per task structure."""
    problem, td = design.problem, design.tasks[owner]
    driven, estimated = task_roles(design, owner)
    states = {b: ca.SX.sym(f"x_{k}", problem.agent(b).n) for k, b in enumerate((*driven, *estimated))}
    literals = problem.required_task(owner).formula.body.literals
    par = ca.SX.sym("p", sum(len(literal_numbers(lit)) for lit in literals))
    values, pos = [], 0
    for lit in literals:
        nums, pos = numbers_symbols(lit, par, pos, lambda b: problem.agent(b).n)
        values.append(literal_expression(lit, states, nums))
    rho = smooth_min_sx(ca.vertcat(*values), td.smoothness)
    grads = [ca.gradient(rho, states[b]) for b in driven]
    gains = [ca.sumsqr(ca.mtimes(problem.agent(b).input_matrix(states[b]).T, gr))
             for b, gr in zip(driven, grads, strict=True)]
    est = ca.vertcat(*[states[b] for b in estimated]) if estimated else ca.SX(0, 1)
    return ca.Function("ascent", [ca.vertcat(*[states[b] for b in driven]), est, par],
                       [rho, ca.vertcat(*grads), ca.vertcat(*gains)])


def task_structure(design: Design, owner: str) -> tuple:
    problem = design.problem
    driven, estimated = task_roles(design, owner)
    roles = {b: ("d", k) for k, b in enumerate(driven)} | {b: ("e", k) for k, b in enumerate(estimated)}
    return (design.tasks[owner].smoothness, tuple(problem.agent(b).n for b in (*driven, *estimated)),
            tuple(id(problem.agent(b).input_matrix) for b in driven),
            tuple(literal_shape(lit, roles) for lit in problem.required_task(owner).formula.body.literals))


def _columns(parts: list[np.ndarray]) -> np.ndarray:
    """One column per task (an empty block for tasks without estimated agents or numbers)."""
    return np.column_stack(parts) if parts[0].size else np.zeros((0, len(parts)))


def _task_gains(design: Design, steps: int = 80) -> dict[str, dict[str, float]]:
    """max over the ascent path of ||g_i(x_i)^T d rho^psi/dx_i||^2 per task and agent i that receives its term.

    The path starts at the initial states (the owner's estimates for estimated agents, which stay there) and
    follows the gradient of rho^psi in the driven agents' states until rho^psi = rho^max (the funnel keeps
    rho^psi below rho^max) or the gradient vanishes. Tasks of one structure ascend together (one mapped call)."""
    problem = design.problem
    groups: dict[tuple, list[str]] = {}
    for owner in design.tasks:
        groups.setdefault(task_structure(design, owner), []).append(owner)
    out: dict[str, dict[str, float]] = {}
    for owners in groups.values():
        fn = gain_function(design, owners[0]).map(len(owners))
        roles = [task_roles(design, a) for a in owners]

        z = _columns([np.concatenate([problem.agent(b).initial_state for b in d]).astype(float) for d, _ in roles])
        fixed = _columns([np.concatenate([np.asarray(problem.initial_estimate(a, b), dtype=float) for b in e]
                                         or [np.zeros(0)]).astype(float)
                          for a, (_, e) in zip(owners, roles, strict=True)])
        par = _columns([np.array([v for lit in problem.required_task(a).formula.body.literals
                                  for v in literal_numbers(lit)], dtype=float) for a in owners])
        rho_max = np.array([design.tasks[a].rho_max for a in owners])
        max_len = 0.02 * (1.0 + np.max(np.abs(z), axis=0))
        best = None
        for _ in range(steps):
            r, gr, gn = (np.array(v.full()) for v in fn(z, fixed, par))
            best = gn if best is None else np.maximum(best, gn)
            gap, norm2 = rho_max - r[0], np.sum(gr * gr, axis=0)
            active = (gap > 1e-6 * (1.0 + np.abs(rho_max))) & (norm2 > 1e-24)
            if not np.any(active):
                break
            safe = np.where(active, norm2, 1.0)
            step = np.where(active, np.minimum(0.25 * gap / safe, max_len / np.sqrt(safe)), 0.0)
            z = z + step * gr
        assert best is not None, "the ascent evaluates the gains at least once (steps >= 1)"
        for k, (a, (driven, _)) in enumerate(zip(owners, roles, strict=True)):
            out[a] = {b: float(best[j, k]) for j, b in enumerate(driven)}
    return out


def _task_bounds(design: Design, grid: np.ndarray, real_axis: float) -> list[StiffnessBound]:
    gains, narrowest = _task_gains(design), {}
    for a, td in design.tasks.items():
        gamma = np.asarray(td.tightened_funnel(grid, design.error_bounds), dtype=float).reshape(-1)
        k = int(np.argmin(gamma))
        narrowest[a] = (float(gamma[k]), float(grid[k]))
    out = []
    for a, per_agent in gains.items():
        width, when = narrowest[a]
        if not width > 0:
            continue  # Gamma_psi <= 0 is Assumption 6's failure, reported by the design
        # Gershgorin row of the coupled tasks' Gram matrix: tasks k that drive an agent i of task a
        row = sum(math.sqrt(per_agent[i] * gk[i]) / (width * narrowest[k][0])
                  for k, gk in gains.items() for i in per_agent if i in gk and narrowest[k][0] > 0)
        own = sum(per_agent.values()) / width**2
        stiffness = TASK_CENTRE_SLOPE * row
        coupled = f", {row / own:.3g} x with the tasks that drive the same agents" if own > 0 and row > own else ""
        out.append(StiffnessBound(
            "task", a, stiffness, real_axis / stiffness if stiffness > 0 else math.inf, when, width, row * width**2,
            f"control funnel of agent {a}'s task: Gamma_psi narrowest {width:.3g} at t = {when:.3g}, "
            f"sum_i ||g_i^T d rho/dx_i||^2 <= {sum(per_agent.values()):.3g} from x(0) to rho^psi = rho^max, "
            f"(J eps)' = {TASK_CENTRE_SLOPE:g} at e = -1/2{coupled}: stiffness {stiffness:.3g} 1/s"))
    return out


def _observer_bounds(design: Design, grid: np.ndarray, real_axis: float) -> list[StiffnessBound]:
    slope = OBSERVER_CENTRE_SLOPE.get(design.gain, OBSERVER_CENTRE_SLOPE["derivative"])
    out = []
    for r, coupling in design.analysis.observers.items():
        lam_max = float(np.max(np.linalg.eigvalsh(np.array(coupling.matrix))))
        widths = [(float(np.min(f.value(grid))), f) for (i, q), f in design.observer_funnels.items() if q == r]
        if not widths:
            continue
        width, f = min(widths, key=lambda w: w[0])
        when = float(grid[int(np.argmin(f.value(grid)))])
        stiffness = slope * lam_max / width**2
        out.append(StiffnessBound(
            "observer", r, stiffness, real_axis / stiffness, when, width, lam_max,
            f"observer funnel of the estimates of agent {r}: rho narrowest {width:.3g} at t = {when:.3g}, "
            f"lambda_max(M_{r}) = {lam_max:.3g}, (J eps)'(0) = {slope:.3g} ({design.gain} gain): "
            f"stiffness {stiffness:.3g} 1/s"))
    return out


def guard_step_size(laws: SystemLaws, dt: float, *, t_end: float | None = None, method: str = "rk4",
                    max_states: int = 300) -> StepSizeGuard:
    """The a-priori guard for a run of ``laws`` at step ``dt`` over [0, t_end] (default: the spec's horizon).
    Above ``max_states`` closed-loop states the dense Jacobian at t = 0 is skipped (its eigenvalues cost O(n^3));
    the funnels' bounds do not depend on the size."""
    design = laws.design
    horizon = design.problem.simulation.t_end if t_end is None else float(t_end)
    grid = np.linspace(0.0, horizon, 2001)
    real_axis = REAL_AXIS[method]
    bounds = _task_bounds(design, grid, real_axis) + _observer_bounds(design, grid, real_axis)
    t0 = check_step_size(laws, dt, max_states=max_states, warn=False)
    if math.isfinite(t0.stiffness):
        limit = t0.limit * real_axis / REAL_AXIS["rk4"] if method != "rk4" else t0.limit
        bounds.append(StiffnessBound(
            "jacobian_t0", None, t0.stiffness, limit, 0.0, None, None,
            f"closed-loop Jacobian at t = 0: max |lambda| = {t0.stiffness:.3g} 1/s"))
    return StepSizeGuard(float(dt), method, tuple(bounds))

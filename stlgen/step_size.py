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
(:mod:`stlgen.certify`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .closed_loop import check_step_size
from .design import Design
from .laws import SystemLaws, task_roles
from .stl import literal_expression, smooth_min_sx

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


def _task_gains(design: Design, owner: str, steps: int = 300) -> dict[str, float]:
    """max over the ascent path of ||g_i(x_i)^T d rho^psi/dx_i||^2 per agent i that receives the task's term.

    The path starts at the initial states (the owner's estimates for estimated agents, which stay there) and
    follows the gradient of rho^psi in the driven agents' states until rho^psi = rho^max (the funnel keeps
    rho^psi below rho^max) or the gradient vanishes."""
    problem, td = design.problem, design.tasks[owner]
    driven, estimated = task_roles(design, owner)
    states = {b: ca.SX.sym(f"x_{k}", problem.agent(b).n) for k, b in enumerate((*driven, *estimated))}
    body = problem.task_of(owner).formula.body
    rho = smooth_min_sx(ca.vertcat(*[literal_expression(lit, states) for lit in body.literals]), td.smoothness)
    x = ca.vertcat(*[states[b] for b in driven])
    grads = [ca.gradient(rho, states[b]) for b in driven]
    gains = [ca.sumsqr(ca.mtimes(problem.agent(b).input_matrix(states[b]).T, gr))
             for b, gr in zip(driven, grads, strict=True)]
    fixed = [states[b] for b in estimated]
    fn = ca.Function("ascent", [x, *fixed], [rho, ca.vertcat(*grads), ca.vertcat(*gains)])
    z = np.concatenate([np.array(problem.agent(b).initial_state, dtype=float) for b in driven])
    others = [np.array(problem.initial_estimate(owner, b), dtype=float) for b in estimated]
    max_len = 0.02 * (1.0 + float(np.max(np.abs(z))))
    best = np.zeros(len(driven))
    for _ in range(steps):
        r, gr, gn = (np.array(v, dtype=float).reshape(-1) for v in fn(z, *others))
        best = np.maximum(best, gn)
        gap, norm2 = td.rho_max - float(r[0]), float(gr @ gr)
        if gap <= 1e-6 * (1.0 + abs(td.rho_max)) or norm2 <= 1e-24:
            break
        z = z + min(0.1 * gap / norm2, max_len / math.sqrt(norm2)) * gr
    return {b: float(v) for b, v in zip(driven, best, strict=True)}


def _task_bounds(design: Design, grid: np.ndarray, real_axis: float) -> list[StiffnessBound]:
    gains, narrowest = {}, {}
    for a, td in design.tasks.items():
        gamma = np.asarray(td.tightened_funnel(grid, design.error_bounds), dtype=float).reshape(-1)
        k = int(np.argmin(gamma))
        narrowest[a] = (float(gamma[k]), float(grid[k]))
        gains[a] = _task_gains(design, a)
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
                    max_states: int = 3000) -> StepSizeGuard:
    """The a-priori guard for a run of ``laws`` at step ``dt`` over [0, t_end] (default: the spec's horizon)."""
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

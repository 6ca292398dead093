"""The whole closed loop as one CasADi function: z' = F(t, z, w), from the per-agent kernels with the same routing as
the generated simulation. Used by the step-size guard (eigenvalues of dF/dz) and as the strongest no-codegen peer
in the benchmarks (CasADi's own ``mapaccum`` RK4). Not used by the compiled path.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import initial_state, make_layout, task_roles


def stacked_rhs(laws: SystemLaws) -> ca.Function:
    """F(t, z, w) -> (dz, u, e_tasks): the closed loop of every agent (eqs. (agent's dynamic), (observer dynamics),
    (agent's input)), messages routed as in the generated simulation."""
    design = laws.design
    problem, an = design.problem, design.analysis
    lay = make_layout(design)
    n_of = {a.id: a.n for a in problem.agents}
    t = ca.SX.sym("t")
    z = ca.SX.sym("z", lay.n_z)
    w = ca.SX.sym("w", lay.n_x)

    def x(a):
        return z[lay.x_offset[a]:lay.x_offset[a] + n_of[a]]

    def xhat(i, r):
        o = lay.estimates[(i, r)]
        return z[o:o + n_of[r]]

    dz: list[ca.SX | None] = [None] * lay.n_z
    received: dict[str, list[ca.SX | None]] = {a: [None] * len(an.term_sources[a]) for a in lay.agents}
    errors = []
    for al in laws.agents:
        i = al.agent
        if al.observer is not None:
            peers, relays, own = [], [], []
            for r in an.estimates[i]:
                inp = an.estimator_inputs[(i, r)]
                own.append(xhat(i, r))
                peers += [xhat(j, r) for j in inp.peers]
                relays += [x(r) for _l in inp.relays]
            out = al.observer.function(t, ca.vertcat(*own), ca.vertcat(*peers) if peers else ca.SX(0, 1),
                                       ca.vertcat(*relays) if relays else ca.SX(0, 1), al.observer_params)
            o = lay.xhat_offset[i]
            for k in range(out[0].numel()):
                dz[o + k] = out[0][k]
        if al.task is not None:
            comm, est = task_roles(design, i)
            nb = [x(b) for b in comm[1:]]
            es = [xhat(i, r) for r in est]
            out = al.task.function(t, x(i), ca.vertcat(*nb) if nb else ca.SX(0, 1),
                                   ca.vertcat(*es) if es else ca.SX(0, 1), al.task_params)
            terms, e = out[0], out[1]
            errors.append(e)
            o = 0
            for b in comm:
                received[b][an.term_sources[b].index(i)] = terms[o:o + n_of[b]]
                o += n_of[b]
    us = []
    for al in laws.agents:
        i = al.agent
        terms_in = ca.vertcat(*_complete(received[i], f'terms received by agent {i}')) if received[i] else ca.SX(0, 1)
        u = al.input.function(x(i), terms_in)
        us.append(u)
        xdot = al.plant.function(x(i), u, w[lay.x_offset[i]:lay.x_offset[i] + n_of[i]])
        for k in range(n_of[i]):
            dz[lay.x_offset[i] + k] = xdot[k]
    return ca.Function("closed_loop", [t, z, w],
                       [ca.vertcat(*_complete(dz, "closed-loop derivative")), ca.vertcat(*us), ca.vertcat(*errors)],
                       ["t", "z", "w"], ["dz", "u", "e"])


def rk4_stability_limit(eigenvalues: np.ndarray) -> float:
    """Largest h with |R(h lambda)| <= 1 for every eigenvalue, R(s) = 1 + s + s^2/2 + s^3/6 + s^4/24 (classic RK4)."""
    lam = np.asarray(eigenvalues, dtype=complex)
    lam = lam[np.abs(lam) > 1e-12]
    if lam.size == 0:
        return math.inf

    lam = lam[lam.real <= 0]  # growing modes of the plant itself are no step-size question
    if lam.size == 0:
        return math.inf

    def stable(h):
        s = h * lam
        r = 1 + s + s**2 / 2 + s**3 / 6 + s**4 / 24
        return bool(np.all(np.abs(r) <= 1 + 1e-12))

    hi = 3.0 / np.max(np.abs(lam))
    lo = 0.0
    if stable(hi):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class StepSizeCheck:
    stiffness: float        # max |lambda| of dF/dz at t = 0
    limit: float            # RK4 stability limit for those eigenvalues
    observer_stiffness: float  # observer linearised at e = 0 on its floor rho_inf (the late, narrow funnel)
    observer_limit: float
    dt: float

    @property
    def ok(self) -> bool:
        return self.dt <= min(self.limit, self.observer_limit)

    @property
    def suggested_dt(self) -> float:
        return 0.5 * min(self.limit, self.observer_limit)

    def as_dict(self) -> dict:
        def num(v):
            return float(v) if math.isfinite(v) else None

        return {"dt": self.dt, "stiffness_t0": num(self.stiffness), "rk4_limit_t0": num(self.limit),
                "observer_floor_stiffness": num(self.observer_stiffness),
                "rk4_limit_observer": num(self.observer_limit), "suggested_dt": num(self.suggested_dt),
                "ok": bool(self.ok)}


#: |R(h lambda)| <= 1 of classic RK4 on the negative real axis for h |lambda| <= this
RK4_REAL_AXIS = 2.785293563405282


def observer_floor_stiffness(design) -> float:
    """max_r lambda_max(M_r) * d(J eps)/de|_{e=0} / rho_inf^2: the observer's stiffness once its funnel sits on
    its floor (it grows as 1/rho^2; 2 ln 2 for the printed gain, 4 for the derivative gain)."""
    slope = 2.0 * math.log(2.0) if design.gain == "printed" else 4.0
    worst = 0.0
    for r, coupling in design.analysis.observers.items():
        lam_max = float(np.max(np.linalg.eigvalsh(np.array(coupling.matrix))))
        floor = min(f.rho_inf for (i, q), f in design.observer_funnels.items() if q == r)
        worst = max(worst, slope * lam_max / floor**2)
    return worst


def check_step_size(laws: SystemLaws, dt: float, *, max_states: int = 3000, warn: bool = True) -> StepSizeCheck:
    """Step-size guard (docs/numerics.md, "Step size"): eigenvalues of the closed-loop Jacobian at t = 0 against RK4's
    stability region, and the observer's stiffness on its floor (the funnels narrow with time, so t = 0 alone
    is optimistic). Above ``max_states`` states only the observer part is checked (stiffness at t = 0 is NaN).
    """
    lay = make_layout(laws.design)
    obs = observer_floor_stiffness(laws.design)
    obs_limit = RK4_REAL_AXIS / obs if obs > 0 else math.inf
    if lay.n_z > max_states:  # no dense eigen-decomposition; the observer part still applies
        stiffness, limit = math.nan, math.inf
    else:
        f = stacked_rhs(laws)
        t, z, w = ca.SX.sym("t"), ca.SX.sym("z", lay.n_z), ca.SX.sym("w", lay.n_x)
        jac = ca.Function("closed_loop_jacobian", [t, z, w], [ca.jacobian(f(t, z, w)[0], z)])
        a = np.array(jac(0.0, initial_state(laws.design), np.zeros(lay.n_x)))
        if np.all(np.isfinite(a)):
            eig = np.linalg.eigvals(a)
            stiffness, limit = (float(np.max(np.abs(eig))) if eig.size else 0.0), float(rk4_stability_limit(eig))
        else:  # a NaN/inf at t = 0: the run itself stops at its first step naming the agent
            stiffness, limit = math.nan, math.inf
    check = StepSizeCheck(stiffness, limit, obs, obs_limit, dt)
    message = step_size_message(check)
    if warn and message is not None:
        warnings.warn(message, stacklevel=2)
    return check


def step_size_message(check: StepSizeCheck) -> str | None:
    """The step-size warning of ``stlgen simulate`` and ``stlgen montecarlo``, or None when ``check.ok``."""
    if check.ok:
        return None
    return (f"dt = {check.dt:g} exceeds RK4's stability limit: {check.limit:.3g} for the closed-loop Jacobian at "
            f"t = 0 (stiffness {check.stiffness:.3g} 1/s), {check.observer_limit:.3g} for the observers on their floor "
            f"(stiffness {check.observer_stiffness:.3g} 1/s); suggested dt <= {check.suggested_dt:.3g}")


def casadi_rk4(laws: SystemLaws, dt: float, steps: int) -> ca.Function:
    """The strongest no-codegen peer: the closed loop integrated by classic RK4 inside CasADi's own ``mapaccum``
    (interpreted SX virtual machine, no C generated). Returns F(z0, t[1 x steps], w[n_w x steps]) -> Z[n_z x steps],
    the state after each step, w held over each step as in the generated simulation."""
    lay = make_layout(laws.design)
    f = stacked_rhs(laws)
    z = ca.SX.sym("z", lay.n_z)
    t = ca.SX.sym("t")
    w = ca.SX.sym("w", lay.n_x)
    k1 = f(t, z, w)[0]
    k2 = f(t + dt / 2, z + dt / 2 * k1, w)[0]
    k3 = f(t + dt / 2, z + dt / 2 * k2, w)[0]
    k4 = f(t + dt, z + dt * k3, w)[0]
    step = ca.Function("rk4_step", [z, t, w], [z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)], {"cse": True})
    return step.mapaccum("rk4_mapaccum", steps)


def _complete(parts: list[ca.SX | None], what: str) -> list[ca.SX]:
    """Every row of a stacked expression, or an error naming the rows no agent wrote (a layout bug)."""
    missing = [k for k, part in enumerate(parts) if part is None]
    if missing:
        raise AssertionError(f"{what}: rows {missing} were never assigned")
    return [part for part in parts if part is not None]

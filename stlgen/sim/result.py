"""The result of a run in either backend (the compiled C loop or the reference): sampled states, estimates, inputs,
funnel errors and the run's status, with the violation (time, agent, funnel) described for people."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from stlgen.design.assembly import Design
from stlgen.laws.layout import make_layout
from stlgen.stl.norms import squared_norms
from stlgen.stl.semantics import signal

STATUS = {0: "ok", 1: "funnel_violation", 2: "funnel_violation", 3: "not_finite", 4: "kernel_failed",
          5: "bad_argument"}


@dataclass(frozen=True, eq=False)
class SimulationResult:
    backend: str
    dt: float
    t_end: float
    steps: int            # steps requested
    steps_done: int       # steps completed
    method: str
    seed: int
    wall_time_s: float
    t: np.ndarray
    x: Mapping[str, np.ndarray]
    u: Mapping[str, np.ndarray]
    w: Mapping[str, np.ndarray]
    xhat: Mapping[tuple[str, str], np.ndarray]
    delta: Mapping[tuple[str, str], np.ndarray]
    observer_error: Mapping[tuple[str, str], np.ndarray]
    e: Mapping[str, np.ndarray]
    robustness_estimated: Mapping[str, np.ndarray]   # smooth rho_hat^psi the controller used (estimates)
    tightened_funnel: Mapping[str, np.ndarray]
    status: str
    violation: dict | None = None
    extra: Mapping = field(default_factory=dict)
    robustness_true: Mapping[str, np.ndarray] = field(default_factory=dict)  # exact rho^psi with true states
    #: exact rho of each conjunct of psi with true states (p x T per task), when the run's caller computed them
    #: (a batch, for all its runs at once); verification computes them itself otherwise
    conjuncts_true: Mapping[str, np.ndarray] = field(default_factory=dict)
    deployment: Mapping | None = None   # sampled-data settings of a run of the deployment harness

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def estimation_error_ratio(self) -> dict[tuple[str, str], np.ndarray]:
        """||x_tilde_r^i(t)|| / delta_r^i(t) for every estimator (must stay < 1)."""
        return {k: np.sqrt(squared_norms(v - self.x[k[1]])) / self.delta[k] for k, v in self.xhat.items()}

    def max_error_ratio(self) -> float:
        ratios = [float(np.max(r)) for r in self.estimation_error_ratio().values() if r.size]
        return max(ratios) if ratios else 0.0

    def report(self) -> dict:
        return {
            "backend": self.backend,
            "dt": self.dt,
            "t_end": self.t_end,
            "steps": self.steps,
            "steps_done": self.steps_done,
            "method": self.method,
            "seed": self.seed,
            "samples": int(self.t.size),
            "wall_time_s": self.wall_time_s,
            "status": self.status,
            "violation": self.violation,
            "observer": {"max_error_ratio": self.max_error_ratio()},
            **({"deployment": dict(self.deployment)} if self.deployment else {}),
        }


def wrap_result(design: Design, backend, dt, t_end, steps, steps_done, method, seed, wall, t, z, u, w, diag, obs,
                status, violation, robustness_true=None, delta_of=None, conjuncts_true=None) -> SimulationResult:
    """The result of a run from its saved arrays. ``u``, ``w``, ``diag`` and ``obs`` may be None (a batch that kept
    the states alone, ``run_compiled_batch(signals="states")``): their signals are then empty mappings."""
    problem = design.problem
    lay = make_layout(design)
    n_of = {a.id: a.n for a in problem.agents}
    m_of = {a.id: a.m for a in problem.agents}
    x = {a: z[:, lay.x_offset[a]:lay.x_offset[a] + n_of[a]] for a in lay.agents}
    uu = {a: u[:, lay.u_offset[a]:lay.u_offset[a] + m_of[a]] for a in lay.agents} if u is not None else {}
    ww = {a: w[:, lay.x_offset[a]:lay.x_offset[a] + n_of[a]] for a in lay.agents} if w is not None else {}
    xhat, delta, oerr = {}, {}, {}
    for (i, r), off in lay.estimates.items():
        xhat[(i, r)] = z[:, off:off + n_of[r]]
        delta[(i, r)] = design.error_bounds[r].value(t) if delta_of is None else delta_of[r][:t.size]
        if obs is not None:
            oerr[(i, r)] = obs[:, off - lay.n_x:off - lay.n_x + n_of[r]]
    e, rho, gam = {}, {}, {}
    for j, a in enumerate(lay.tasks if diag is not None else ()):
        e[a], rho[a], gam[a] = diag[:, 3 * j], diag[:, 3 * j + 1], diag[:, 3 * j + 2]
    return SimulationResult(
        backend=backend, dt=dt, t_end=t_end, steps=steps, steps_done=steps_done, method=method, seed=seed,
        wall_time_s=wall, t=t, x=x, u=uu, w=ww, xhat=xhat, delta=delta, observer_error=oerr, e=e,
        robustness_estimated=rho, tightened_funnel=gam, status=status, violation=violation,
        robustness_true=(robustness_true if robustness_true is not None else
                         {t.agent: signal(t.formula.body, x) for t in problem.tasks} if t.size else {}),
        conjuncts_true=conjuncts_true or {})


def describe_violation(design: Design, status: int, t: float, agent_index: int, index: int, value: float):
    """The run's stop reason, naming the agent and the task or estimator."""
    if status == 0:
        return None
    an = design.analysis
    agents = design.problem.agent_ids
    agent = agents[agent_index] if 0 <= agent_index < len(agents) else None
    info = {"t": float(t), "agent": agent, "kind": None, "value": float(value) if math.isfinite(value) else str(value)}
    if status == 1:
        info["kind"] = "task"
        info["message"] = (f"t = {t:.6g}: funnel of agent {agent}'s task violated, e^psi = {value:.6g} "
                           "left (-1, 0)")
    elif status == 2:
        info["kind"] = "observer"
        off = 0
        for r in (an.estimates[agent] if agent is not None else ()):
            n = design.problem.agent(r).n
            if index < off + n:
                info["estimated"] = r
                info["component"] = index - off
                break
            off += n
        info["message"] = (f"t = {t:.6g}: observer funnel of agent {agent}'s estimate of agent "
                           f"{info.get('estimated')} violated, |e| = {abs(value):.6g} >= 1")
    elif status == 3:
        info["kind"] = "not_finite"
        info["message"] = f"t = {t:.6g}: a non-finite value appeared in agent {agent}'s dynamics"
    else:
        info["kind"] = STATUS.get(status, "error")
        info["message"] = f"t = {t:.6g}: simulation stopped with status {status}"
    return info

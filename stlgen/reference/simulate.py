"""The independent reference backend: the closed loop of Sections 2.5, 3 and 4 derived with sympy and evaluated
with numpy, integrated by a Python fixed-step loop that mirrors the generated C simulation.

It shares with the CasADi path only the problem description (whose dynamics are CasADi functions: they are read
instruction by instruction into sympy, :func:`casadi_to_sympy`), the designed numbers
(:class:`stlgen.design.assembly.Design`)
and layout helpers (offsets, orderings). The laws themselves are written here again from the paper:

- observer (eq. (observer dynamics)), per estimated agent r and coordinate c:
  xi = sum_peers (xhat_r^i - xhat_r^l) + sum_relays (xhat_r^i - x_r), rho = (rho0 - rho_inf) e^{-decay t} + rho_inf,
  e = xi / rho, eps = ln((1 + e)/(1 - e)), J = ln(2/(1 - e^2)) ("printed") or 2/(1 - e^2) ("derivative"),
  xhat_dot = -J eps / rho;
- task terms (Section 3, eq. (agent's input)): per conjunct rho_j and its gradient (``sympy.diff``), the
  tightened funnels Gamma_j = gamma_j - rho^t_j; the smooth minima -(1/eta) ln sum exp(-eta v_j) are taken at
  evaluation time with the max-shift (the gradient of the smooth min is the softmax-weighted sum of the gradients);
  e = (rho_hat - rho_max)/Gamma_psi, eps = ln(-(e + 1)/e), J = -1/(e(e + 1)), term_j = d rho_hat/dx_j J eps / Gamma_psi;
- input u_i = -g_i(x_i)^T sum of the received terms; plant x' = f(x) + g(x) u + w.

One module per concept: :mod:`stlgen.reference.predicates` (CasADi -> sympy, predicates, exact lambdify),
:mod:`stlgen.reference.observer`, :mod:`stlgen.reference.task`, :mod:`stlgen.reference.agent` (input and plant),
:mod:`stlgen.reference.routing` (where each agent's parts live, the routing of the task terms); this module
assembles them (:class:`ReferenceLaws`) and integrates (:func:`run_reference`).

:func:`run_reference` integrates with the same fixed-step methods, the same disturbance draws, the same funnel checks
at every stage and the same sample layout as ``<name>_simulate`` in ``templates/sim.c.j2``, and returns the same
:class:`stlgen.sim.compiled.SimulationResult` as :func:`stlgen.sim.compiled.run_compiled` (backend ``"reference"``).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from stlgen.design.assembly import Design
from stlgen.laws.layout import initial_state, make_layout
from stlgen.reference.agent import agent_laws
from stlgen.reference.observer import observer_law
from stlgen.reference.predicates import literal_sympy, predicate_sympy
from stlgen.reference.routing import AgentRef, route_terms
from stlgen.reference.task import task_law
from stlgen.sim.disturbance import DisturbanceSource
from stlgen.sim.result import STATUS, SimulationResult, describe_violation, wrap_result
from stlgen.sim.settings import run_settings
from stlgen.sympy_bridge import casadi_to_sympy

__all__ = ["casadi_to_sympy", "predicate_sympy", "literal_sympy", "ReferenceLaws", "run_reference"]


class _Violation(Exception):
    def __init__(self, status: int, t: float, agent: int, index: int, value: float):
        super().__init__(status, t, agent, index, value)
        self.status, self.t, self.agent, self.index, self.value = status, t, agent, index, float(value)


class ReferenceLaws:
    """The sympy-derived laws of every agent (:mod:`stlgen.reference.observer`, :mod:`stlgen.reference.task`,
    :mod:`stlgen.reference.agent`), with the argument layouts of the CasADi kernels of :mod:`stlgen.laws.kernels`
    (``build_observer``, ``build_task``, ``build_input``, ``build_plant``), minus the parameter vector: the designed
    numbers are constants here."""

    def __init__(self, design: Design):
        self.design = design
        problem, an = design.problem, design.analysis
        self.layout = lay = make_layout(design)
        n_of = {a.id: a.n for a in problem.agents}
        idx_of = {a: k for k, a in enumerate(lay.agents)}
        self.agents: dict[str, AgentRef] = {}
        for a in problem.agents:
            i, k = a.id, idx_of[a.id]
            self.agents[i] = AgentRef(
                agent=i, index=k, n=a.n, m=a.m, x_offset=lay.x_offset[i], u_offset=lay.u_offset[i],
                laws=agent_laws(a, k, len(an.term_sources[i])),
                observer=observer_law(design, i, lay) if an.estimates[i] else None,
                task=task_law(design, i, lay, n_of) if i in design.tasks else None)
        self._n_terms = route_terms(design, lay, self.agents, n_of)
        self._order = [self.agents[a] for a in lay.agents]
        self._observers = [(r, r.observer) for r in self._order if r.observer is not None]
        self._n_z, self._n_x, self._n_u, self._n_obs = lay.n_z, lay.n_x, lay.n_u, lay.n_obs
        self._tasks = [(r, r.task) for r in (self.agents[a] for a in lay.tasks) if r.task is not None]
        if len(self._tasks) != len(lay.tasks):
            raise ValueError("the layout lists a tasked agent without a task law")
        self._state_agent = [idx_of[a] for a in lay.agents for _ in range(n_of[a])]
        self._estimate_agent = [idx_of[a] for a in lay.agents for r in an.estimates[a] for _ in range(n_of[r])]

    def _evaluate(self, t: float, zl: list, wl: list, check: bool):
        """(dz, u, diag, obs) as lists; with ``check`` the funnel tests of the C simulation raise _Violation
        (same order as ``<name>_rhs``: observers in agent order, then tasks, then non-finite derivatives)."""
        dz = [0.0] * self._n_z
        obs = [0.0] * self._n_obs
        n_x = self._n_x
        for ref, observer in self._observers:
            out = observer.function(t, *observer.gather(zl))
            nh, o = observer.n_hat, observer.xhat_offset
            dz[o:o + nh] = out[:nh]
            errs = out[nh:]
            obs[o - n_x:o - n_x + nh] = errs
            if check:
                for c, e in enumerate(errs):
                    if not abs(e) < 1.0:
                        raise _Violation(2, t, ref.index, c, e)
        terms = [0.0] * self._n_terms
        diag: list[float] = []
        for ref, law in self._tasks:
            tt, e, rho_hat, g_psi = law.combine(law.function(t, *law.gather(zl)))
            if check and not -1.0 < e < 0.0:
                raise _Violation(1, t, ref.index, -1, e)
            diag += (e, rho_hat, g_psi)
            for dst, src, n in ref.term_dest:
                terms[dst:dst + n] = tt[src:src + n]
        u_all = [0.0] * self._n_u
        for ref in self._order:
            xo, n = ref.x_offset, ref.n
            x = zl[xo:xo + n]
            u = ref.laws.input(*x, *terms[ref.terms_in_start:ref.terms_in_stop])
            u_all[ref.u_offset:ref.u_offset + ref.m] = u
            dz[xo:xo + n] = ref.laws.plant(*x, *u, *wl[xo:xo + n])
        if check and not math.isfinite(sum(dz)):
            for k, v in enumerate(dz):
                if not math.isfinite(v):
                    agent = self._state_agent[k] if k < n_x else self._estimate_agent[k - n_x]
                    raise _Violation(3, t, agent, k, v)
        return dz, u_all, diag, obs

    # ---------------------------------------------------------------------------------- public, per agent
    def observer(self, i, t, xhat, peer_estimates, relayed_states):
        """Agent i's observer (``build_observer`` layout) -> (xhat_dot, observer_error)."""
        law = self.agents[str(i)].observer
        if law is None:
            return np.zeros(0), np.zeros(0)
        args = [*np.ravel(xhat), *np.ravel(peer_estimates), *np.ravel(relayed_states)]
        with np.errstate(all="ignore"):
            out = np.array(law.function(float(t), *[float(v) for v in args]), dtype=float)
        return out[:law.n_hat], out[law.n_hat:]

    def task_terms(self, i, t, x_own, x_neighbors, xhat_task):
        """Agent i's task terms (``build_task`` layout) -> (terms, e, rho_hat, Gamma_psi)."""
        law = self.agents[str(i)].task
        if law is None:
            raise KeyError(f"agent {i} has no task")
        args = [*np.ravel(x_own), *np.ravel(x_neighbors), *np.ravel(xhat_task)]
        with np.errstate(all="ignore"):
            out = law.function(float(t), *[float(v) for v in args])
            terms, e, rho_hat, g_psi = law.combine([float(v) for v in out])
        return np.array(terms, dtype=float), float(e), float(rho_hat), float(g_psi)

    def input(self, i, x_own, terms_in):
        """u_i of eq. (agent's input) from the received terms (``build_input`` layout)."""
        laws = self.agents[str(i)].laws
        return np.array(laws.input(*[float(v) for v in np.ravel(x_own)],
                                   *[float(v) for v in np.ravel(terms_in)]), dtype=float)

    def plant(self, i, x, u, w):
        """x' = f(x) + g(x) u + w (``build_plant`` layout)."""
        vals = [*np.ravel(x), *np.ravel(u), *np.ravel(w)]
        return np.array(self.agents[str(i)].laws.plant(*[float(v) for v in vals]), dtype=float)

    def rhs(self, t, z, w):
        """The stacked closed loop: (dz, u, diag, obs), diag = (e, rho_hat, Gamma_psi) per task (Layout order),
        obs = the observer normalized errors. No funnel checks (values outside the funnels give NaN)."""
        with np.errstate(all="ignore"):
            dz, u, diag, obs = self._evaluate(float(t), [float(v) for v in np.ravel(z)],
                                              [float(v) for v in np.ravel(w)], False)
        return (np.array(dz, dtype=float), np.array(u, dtype=float), np.array(diag, dtype=float),
                np.array(obs, dtype=float))


# ----------------------------------------------------------------------------------------------------------
# The simulation loop (templates/sim.c.j2, <name>_simulate)
# ----------------------------------------------------------------------------------------------------------
def run_reference(design: Design, *, dt: float | None = None, t_end: float | None = None,
                  save_every: int | None = None, method: str | None = None, seed: int | None = None,
                  progress: bool = True, laws: ReferenceLaws | None = None) -> SimulationResult:
    """Integrate the reference closed loop exactly as the generated C does (same methods, disturbance draws,
    stage times, funnel checks at every stage, samples); returns a :class:`SimulationResult` (backend
    ``"reference"``). ``laws`` reuses an already built :class:`ReferenceLaws`."""
    from tqdm import tqdm

    dt, t_end, save_every, method, seed = run_settings(design, dt, t_end, save_every, method, seed)
    ref = ReferenceLaws(design) if laws is None else laws
    lay = ref.layout
    steps = int(round(t_end / dt))
    source = DisturbanceSource(design.problem.disturbance, design.problem.agents, seed=seed % (1 << 64))
    samples = _Samples(steps // save_every + 1, lay)
    z = np.array(initial_state(design), dtype=float)
    status, violation_args = 0, None
    step = 0
    bar = tqdm(total=steps, disable=not progress, file=sys.stderr, unit="step", desc="reference", mininterval=0.5)
    start = time.perf_counter()
    try:
        with np.errstate(all="ignore"):
            if not np.all(np.isfinite(z)):
                where = int(np.flatnonzero(~np.isfinite(z))[0])
                raise _Violation(3, 0.0, -1, where, z[where])
            for step in range(steps + 1):
                t = float(step) * dt
                w = np.asarray(source(t, step, dt), dtype=float)
                dz1, u1, d1, o1 = ref._evaluate(t, z.tolist(), w.tolist(), True)
                if step % save_every == 0:
                    samples.save(t, z, u1, w, d1, o1)
                if step == steps:
                    break
                z = _integrate(ref, method, source, z, np.array(dz1), t, step, dt)
                if not np.all(np.isfinite(z)):
                    where = int(np.flatnonzero(~np.isfinite(z))[0])
                    agent = ref._state_agent[where] if where < lay.n_x else ref._estimate_agent[where - lay.n_x]
                    raise _Violation(3, t + dt, agent, where, z[where])
                bar.update(1)
    except _Violation as v:
        status, violation_args = v.status, (v.t, v.agent, v.index, v.value)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    violation = describe_violation(design, status, *violation_args) if status and violation_args else None
    return wrap_result(design, "reference", dt, t_end, steps, step, method, seed, wall, *samples.arrays(),
                       STATUS.get(status, "error"), violation)


class _Samples:
    """The saved samples of a run: t, z, u, w, the task diagnostics and the observer errors."""

    def __init__(self, n_s: int, lay):
        self.t = np.zeros(n_s)
        self.z = np.zeros((n_s, lay.n_z))
        self.u = np.zeros((n_s, lay.n_u))
        self.w = np.zeros((n_s, lay.n_w))
        self.diag = np.zeros((n_s, 3 * len(lay.tasks)))
        self.obs = np.zeros((n_s, lay.n_obs))
        self.saved = 0

    def save(self, t, z, u, w, diag, obs) -> None:
        k = self.saved
        self.t[k], self.z[k], self.u[k], self.w[k], self.diag[k], self.obs[k] = t, z, u, w, diag, obs
        self.saved += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = self.saved
        return self.t[:n], self.z[:n], self.u[:n], self.w[:n], self.diag[:n], self.obs[:n]


def _integrate(ref: ReferenceLaws, method: str, source, z, k1, t: float, step: int, dt: float):
    """One step of ``method`` from z with its first stage k1 (templates/sim.c.j2's stage loop, in numpy)."""
    if method == "euler":
        return z + dt * k1
    half = 0.5 * dt

    def stage(tt, zz, ww):
        dz, _u, _d, _o = ref._evaluate(tt, zz.tolist(), ww.tolist(), True)
        return np.array(dz)

    w = np.asarray(source(t + half, step, dt), dtype=float)
    k2 = stage(t + half, z + half * k1, w)
    if method == "rk2":
        return z + dt * k2
    k3 = stage(t + half, z + half * k2, w)
    w = np.asarray(source(t + dt, step, dt), dtype=float)
    k4 = stage(t + dt, z + dt * k3, w)
    return z + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

"""The independent reference backend: the closed loop of Sections 2.5, 3 and 4 derived with sympy and evaluated
with numpy, integrated by a Python fixed-step loop that mirrors the generated C simulation.

It shares with the CasADi path only the problem description (whose dynamics are CasADi functions: they are read
instruction by instruction into sympy, :func:`casadi_to_sympy`), the designed numbers (:class:`stlgen.design.Design`)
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

:func:`run_reference` integrates with the same fixed-step methods, the same disturbance draws, the same funnel checks
at every stage and the same sample layout as ``<name>_simulate`` in ``templates/sim.c.j2``, and returns the same
:class:`stlgen.simulate.SimulationResult` as :func:`stlgen.simulate.run_compiled` (backend ``"reference"``).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter

from .closed_loop import initial_state
from .design import Design
from .disturbance import DisturbanceSource
from .laws import make_layout, observer_layout, task_roles
from .simulate import STATUS, SimulationResult, _wrap, describe_violation, run_settings
from .stl import NORM_GUARD, Ball, General, Linear, Negation, Relative

__all__ = ["casadi_to_sympy", "predicate_sympy", "literal_sympy", "ReferenceLaws", "run_reference"]


# ----------------------------------------------------------------------------------------------------------
# CasADi Function -> sympy, by walking the instruction list
# ----------------------------------------------------------------------------------------------------------
def _indicator(rel) -> sp.Expr:
    return sp.Piecewise((sp.Integer(1), rel), (sp.Integer(0), True))


def _truthy(a) -> sp.Basic:
    return sp.Ne(a, 0)


_UNARY: dict[int, Callable] = {
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_NEG: lambda a: -a,
    ca.OP_SQ: lambda a: a**2,
    ca.OP_TWICE: lambda a: 2 * a,
    ca.OP_INV: lambda a: 1 / a,
    ca.OP_SQRT: sp.sqrt,
    ca.OP_EXP: sp.exp,
    ca.OP_LOG: sp.log,
    ca.OP_SIN: sp.sin,
    ca.OP_COS: sp.cos,
    ca.OP_TAN: sp.tan,
    ca.OP_ASIN: sp.asin,
    ca.OP_ACOS: sp.acos,
    ca.OP_ATAN: sp.atan,
    ca.OP_SINH: sp.sinh,
    ca.OP_COSH: sp.cosh,
    ca.OP_TANH: sp.tanh,
    ca.OP_ASINH: sp.asinh,
    ca.OP_ACOSH: sp.acosh,
    ca.OP_ATANH: sp.atanh,
    ca.OP_FABS: sp.Abs,
    ca.OP_SIGN: sp.sign,
    ca.OP_FLOOR: sp.floor,
    ca.OP_CEIL: sp.ceiling,
    ca.OP_ERF: sp.erf,
    ca.OP_EXPM1: lambda a: sp.exp(a) - 1,
    ca.OP_LOG1P: lambda a: sp.log(1 + a),
    ca.OP_NOT: lambda a: _indicator(sp.Eq(a, 0)),
}

_BINARY: dict[int, Callable] = {
    ca.OP_ADD: lambda a, b: a + b,
    ca.OP_SUB: lambda a, b: a - b,
    ca.OP_MUL: lambda a, b: a * b,
    ca.OP_DIV: lambda a, b: a / b,
    ca.OP_POW: lambda a, b: a**b,
    ca.OP_CONSTPOW: lambda a, b: a**b,
    ca.OP_FMIN: sp.Min,
    ca.OP_FMAX: sp.Max,
    ca.OP_ATAN2: sp.atan2,
    ca.OP_HYPOT: lambda a, b: sp.sqrt(a**2 + b**2),
    ca.OP_COPYSIGN: lambda a, b: sp.Abs(a) * sp.Piecewise((-1, b < 0), (1, True)),
    ca.OP_LT: lambda a, b: _indicator(sp.Lt(a, b)),
    ca.OP_LE: lambda a, b: _indicator(sp.Le(a, b)),
    ca.OP_EQ: lambda a, b: _indicator(sp.Eq(a, b)),
    ca.OP_NE: lambda a, b: _indicator(sp.Ne(a, b)),
    ca.OP_AND: lambda a, b: _indicator(sp.And(_truthy(a), _truthy(b))),
    ca.OP_OR: lambda a, b: _indicator(sp.Or(_truthy(a), _truthy(b))),
    ca.OP_IF_ELSE_ZERO: lambda c, a: sp.Piecewise((a, _truthy(c)), (sp.Integer(0), True)),
}

_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def _constant(value: float) -> sp.Expr:
    if math.isfinite(value) and value == int(value) and abs(value) < 2**53:
        return sp.Integer(int(value))
    if math.isnan(value):
        return sp.nan
    if math.isinf(value):
        return sp.oo if value > 0 else -sp.oo
    return sp.Float(value)  # 53-bit: exactly the double (printed exactly by _ExactPrinter)


def casadi_to_sympy(f: ca.Function, inputs: Sequence[Sequence[sp.Expr]]) -> list[sp.Matrix]:
    """The outputs of the CasADi function ``f`` as dense sympy matrices, for the given inputs.

    ``inputs[k]`` holds the entries of input k in column-major (CasADi) order. ``f`` is read instruction by
    instruction (``f.instruction_id/input/output/constant``); an MX function is expanded to SX first. An opcode
    without a sympy counterpart raises :class:`NotImplementedError` naming it.
    """
    if not f.is_a("SXFunction"):
        try:
            f = f.expand()
        except Exception as exc:  # pragma: no cover - CasADi decides what expands
            raise NotImplementedError(f"cannot expand CasADi function {f.name()!r} to SX: {exc}") from exc
    if len(inputs) != f.n_in():
        raise ValueError(f"{f.name()}: {f.n_in()} inputs expected, got {len(inputs)}")
    in_entries = []
    for k in range(f.n_in()):
        spk = f.sparsity_in(k)
        vals = list(inputs[k])
        if len(vals) != spk.numel():
            raise ValueError(f"{f.name()}: input {k} has {spk.numel()} entries, got {len(vals)}")
        rows, cols = spk.row(), spk.get_col()
        in_entries.append([vals[r + c * spk.size1()] for r, c in zip(rows, cols)])
    outs = []
    out_pos = []
    for k in range(f.n_out()):
        spk = f.sparsity_out(k)
        outs.append(sp.zeros(spk.size1(), spk.size2()))
        out_pos.append(list(zip(spk.row(), spk.get_col())))
    work: dict[int, sp.Expr] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_INPUT:
            work[o[0]] = in_entries[i[0]][i[1]]
        elif op == ca.OP_OUTPUT:
            r, c = out_pos[o[0]][o[1]]
            outs[o[0]][r, c] = work[i[0]]
        elif op == ca.OP_CONST:
            work[o[0]] = _constant(float(f.instruction_constant(k)))
        elif op in _UNARY:
            work[o[0]] = _UNARY[op](work[i[0]])
        elif op in _BINARY:
            work[o[0]] = _BINARY[op](work[i[0]], work[i[1]])
        else:
            name = _OP_NAMES.get(op, f"opcode {op}")
            raise NotImplementedError(
                f"CasADi function {f.name()!r}: instruction {k} uses {name}, which the sympy reference does not "
                "translate")
    return outs


# ----------------------------------------------------------------------------------------------------------
# Predicates in sympy, from their numbers
# ----------------------------------------------------------------------------------------------------------
def _num(v: float) -> sp.Expr:
    return _constant(float(v))


def _norm_power(v: Sequence[sp.Expr], squared: bool) -> sp.Expr:
    vv = sp.Add(*[c**2 for c in v])
    return vv if squared else sp.sqrt(vv + _num(NORM_GUARD) ** 2)


def predicate_sympy(form, states: Mapping[str, Sequence[sp.Expr]]) -> sp.Expr:
    """P(x) of a predicate form (Ball, Relative, Linear, General) over sympy states (agent id -> entries)."""
    if isinstance(form, Ball):
        x = states[form.agent]
        v = [x[k] - _num(c) for k, c in enumerate(form.center)]
        return _num(form.bound) - _norm_power(v, form.squared)
    if isinstance(form, Relative):
        x, y = states[form.agent], states[form.other]
        v = [x[k] - y[k] - _num(c) for k, c in enumerate(form.offset)]
        return _num(form.bound) - _norm_power(v, form.squared)
    if isinstance(form, Linear):
        total = sp.Integer(0)
        for agent, coef in form.coefficients:
            x = states[agent]
            total += sp.Add(*[_num(a) * x[k] for k, a in enumerate(coef)])
        return _num(form.offset) - total
    if isinstance(form, General):
        (out, *_rest) = casadi_to_sympy(form.function, [list(states[a]) for a in form.agents])
        if out.shape != (1, 1):
            raise ValueError(f"general predicate {form.text!r} returns shape {out.shape}, expected a scalar")
        return out[0, 0]
    raise TypeError(f"unknown predicate form {form!r}")


def literal_sympy(literal, states) -> sp.Expr:
    """rho of a literal: P for a predicate, -P for its negation."""
    if isinstance(literal, Negation):
        return -predicate_sympy(literal.predicate.form, states)
    return predicate_sympy(literal.form, states)


# ----------------------------------------------------------------------------------------------------------
# lambdify with exact constants
# ----------------------------------------------------------------------------------------------------------
class _ExactPrinter(NumPyPrinter):
    """NumPy printer that writes every float constant with ``repr`` (17 significant digits where needed), so the
    generated function uses exactly the double the problem or the design gave (sympy prints 15 digits)."""

    def _print_Float(self, expr):
        return repr(float(expr))


def _lambdify(args, exprs):
    printer = _ExactPrinter({"fully_qualified_modules": False, "inline": True, "allow_unknown_functions": True,
                             "user_functions": {}})
    return sp.lambdify(args, list(exprs), modules="numpy", printer=printer, cse=True)


# ----------------------------------------------------------------------------------------------------------
# Per-agent reference laws
# ----------------------------------------------------------------------------------------------------------
class _Violation(Exception):
    def __init__(self, status: int, t: float, agent: int, index: int, value: float):
        super().__init__(status, t, agent, index, value)
        self.status, self.t, self.agent, self.index, self.value = status, t, agent, index, float(value)


def _gather(idx: Sequence[int]) -> Callable[[list], list]:
    idx = list(idx)
    if not idx:
        return lambda zl: []
    return lambda zl: [zl[k] for k in idx]


@dataclass
class _AgentRef:
    agent: str
    index: int
    n: int
    m: int
    # observer
    obs_fn: Callable | None = None
    n_hat: int = 0
    obs_gather: Callable | None = None
    xhat_offset: int = 0
    # task
    task_fn: Callable | None = None
    task_index: int = -1
    p: int = 0
    n_comm: int = 0
    rho_max: float = 0.0
    eta: float = 1.0
    task_gather: Callable | None = None
    term_dest: tuple = ()   # (offset in the terms buffer, offset in this task's terms, size) per receiver
    terms_in_start: int = 0  # this agent's received terms in the buffer
    terms_in_stop: int = 0
    # input and plant
    input_fn: Callable | None = None
    n_sources: int = 0
    plant_fn: Callable | None = None
    x_offset: int = 0
    u_offset: int = 0


class ReferenceLaws:
    """The sympy-derived laws of every agent, with the argument layouts of the CasADi kernels of
    :mod:`stlgen.laws` (``build_observer``, ``build_task``, ``build_input``, ``build_plant``), minus the parameter
    vector: the designed numbers are constants here."""

    def __init__(self, design: Design):
        self.design = design
        problem, an = design.problem, design.analysis
        self.layout = lay = make_layout(design)
        self.agents: dict[str, _AgentRef] = {}
        n_of = {a.id: a.n for a in problem.agents}
        idx_of = {a: k for k, a in enumerate(lay.agents)}
        for a in problem.agents:
            i = a.id
            k = idx_of[i]
            ref = _AgentRef(agent=i, index=k, n=a.n, m=a.m, x_offset=lay.x_offset[i], u_offset=lay.u_offset[i])
            x = [sp.Symbol(f"x{k}_{c}", real=True) for c in range(a.n)]
            f_expr, = casadi_to_sympy(a.drift, [x])
            g_expr, = casadi_to_sympy(a.input_matrix, [x])
            if f_expr.shape != (a.n, 1) or g_expr.shape != (a.n, a.m):
                raise ValueError(f"agent {i}: drift {f_expr.shape} / input matrix {g_expr.shape} have the wrong shape")
            # input u = -g^T sum terms (eq. (agent's input))
            ref.n_sources = len(an.term_sources[i])
            terms = [sp.Symbol(f"terms{k}_{s}_{c}", real=True) for s in range(ref.n_sources) for c in range(a.n)]
            total = sp.Matrix([sp.Add(*[terms[s * a.n + c] for s in range(ref.n_sources)]) for c in range(a.n)])
            u_expr = -(g_expr.T * total)
            ref.input_fn = _lambdify([*x, *terms], list(u_expr))
            # plant x' = f + g u + w
            u = [sp.Symbol(f"u{k}_{c}", real=True) for c in range(a.m)]
            w = [sp.Symbol(f"w{k}_{c}", real=True) for c in range(a.n)]
            xdot = f_expr + g_expr * sp.Matrix(u) + sp.Matrix(w)
            ref.plant_fn = _lambdify([*x, *u, *w], list(xdot))
            if an.estimates[i]:
                self._build_observer(ref, design, lay, n_of)
            if i in design.tasks:
                ref.task_index = lay.tasks.index(i)
                self._build_task(ref, design, lay, n_of)
            self.agents[i] = ref
        # routing of the task terms (as the C's TERM_DEST): one buffer grouped by receiver, in term_sources order;
        # the term of task agent i for receiver b goes to slot term_sources[b].index(i) of b's group
        start, pos = {}, 0
        for b in lay.agents:
            start[b] = pos
            ref = self.agents[b]
            ref.terms_in_start, ref.terms_in_stop = pos, pos + len(an.term_sources[b]) * n_of[b]
            pos = ref.terms_in_stop
        self._n_terms = pos
        for i in lay.tasks:
            comm, _est = task_roles(design, i)
            dest, src = [], 0
            for b in comm:
                dest.append((start[b] + an.term_sources[b].index(i) * n_of[b], src, n_of[b]))
                src += n_of[b]
            self.agents[i].term_dest = tuple(dest)
        self._order = [self.agents[a] for a in lay.agents]
        self._observers = [r for r in self._order if r.obs_fn is not None]
        self._n_z, self._n_x, self._n_u, self._n_obs = lay.n_z, lay.n_x, lay.n_u, lay.n_obs
        self._tasks = [self.agents[a] for a in lay.tasks]
        self._state_agent = [idx_of[a] for a in lay.agents for _ in range(n_of[a])]
        self._estimate_agent = [idx_of[a] for a in lay.agents for r in an.estimates[a] for _ in range(n_of[r])]

    # ---------------------------------------------------------------------------------- construction
    @staticmethod
    def _build_observer(ref: _AgentRef, design: Design, lay, n_of) -> None:
        i = ref.agent
        an = design.analysis
        t = sp.Symbol("t", real=True)
        layout = observer_layout(design, i)
        ref.n_hat = sum(n for _, n, _, _ in layout)
        xhat = [sp.Symbol(f"xhat_{c}", real=True) for c in range(ref.n_hat)]
        peers = [sp.Symbol(f"peer_{c}", real=True) for c in range(sum(n * q for _, n, q, _ in layout))]
        relays = [sp.Symbol(f"relay_{c}", real=True) for c in range(sum(n * q for _, n, _, q in layout))]
        dots, errs = [], []
        oh = op = oq = 0
        for r, n, n_peers, n_relays in layout:
            fun = design.observer_funnels[(i, r)]
            if fun.funnel is not None:  # a user-given prescribed performance function of t
                rho = casadi_to_sympy(fun.funnel, [[t]])[0][0]
            else:
                rho = (_num(fun.rho0) - _num(fun.rho_inf)) * sp.exp(-_num(fun.decay) * t) + _num(fun.rho_inf)
            for c in range(n):
                own = xhat[oh + c]
                xi = sp.Add(*[own - peers[op + l * n + c] for l in range(n_peers)],
                            *[own - relays[oq + q * n + c] for q in range(n_relays)])
                e = xi / rho
                eps = sp.log((1 + e) / (1 - e))
                jac = 2 / (1 - e**2) if design.gain == "derivative" else sp.log(2 / (1 - e**2))
                dots.append(-jac * eps / rho)
                errs.append(e)
            oh += n
            op += n * n_peers
            oq += n * n_relays
        # z indices of the arguments, in the kernel's order: own estimates, peers' estimates, relayed states
        inputs = an.estimator_inputs
        own_idx, peer_idx, relay_idx = [], [], []
        for r, n, _np, _nq in layout:
            o = lay.estimates[(i, r)]
            own_idx += range(o, o + n)
            for l in inputs[(i, r)].peers:
                o = lay.estimates[(l, r)]
                peer_idx += range(o, o + n)
            for _l in inputs[(i, r)].relays:
                o = lay.x_offset[r]
                relay_idx += range(o, o + n)
        gather = own_idx + peer_idx + relay_idx
        ref.obs_gather = _gather(gather)
        ref.xhat_offset = lay.xhat_offset[i]
        ref.obs_fn = _lambdify([t, *xhat, *peers, *relays], [*dots, *errs])

    @staticmethod
    def _build_task(ref: _AgentRef, design: Design, lay, n_of) -> None:
        i = ref.agent
        problem = design.problem
        td = design.tasks[i]
        task = problem.task_of(i)
        comm, est = task_roles(design, i)
        t = sp.Symbol("t", real=True)
        states: dict[str, list] = {}
        for a in comm:
            states[a] = [sp.Symbol(f"x_{a}_{c}", real=True) for c in range(n_of[a])]
        for a in est:
            states[a] = [sp.Symbol(f"xhat_{a}_{c}", real=True) for c in range(n_of[a])]
        # the symbols get safe names for lambdify (agent ids may be any text)
        safe = {}
        for a in (*comm, *est):
            for c, s in enumerate(states[a]):
                safe[s] = sp.Symbol(f"s{len(safe)}", real=True)
        comm_syms = [s for a in comm for s in states[a]]
        rhos, gammas = [], []
        for lit, cd in zip(task.formula.body.literals, td.conjuncts):
            rhos.append(literal_sympy(lit, states))
            f = cd.funnel
            gamma = (_num(f.gamma0) - _num(f.gamma_inf)) * sp.exp(-_num(f.decay) * t) + _num(f.gamma_inf)
            tight = cd.tightening
            if tight.kind == "none":
                rt = sp.Integer(0)
            else:
                d = sp.Integer(0)
                for r, wgt in tight.weights:
                    b = design.error_bounds[r]
                    if b.funnel is not None:
                        delta = _num(b.scale) * casadi_to_sympy(b.funnel, [[t]])[0][0]
                    else:
                        ex = sp.exp(-_num(b.decay) * t)
                        delta = _num(b.scale) * sp.sqrt(_num(b.quadratic) * ex**2 + _num(b.linear) * ex
                                                        + _num(b.constant))
                    d += _num(wgt) * delta
                radius = _num(tight.radius)
                if tight.kind == "radius_squared":
                    rt = radius**2 - sp.Max(radius - d, 0) ** 2
                elif tight.kind == "radius_squared_outside":
                    rt = 2 * radius * d + d**2
                elif tight.kind == "lipschitz":
                    rt = d
                else:
                    raise NotImplementedError(f"tightening kind {tight.kind!r}")
            gammas.append(gamma - rt)
        grads = [sp.diff(rho, s) for rho in rhos for s in comm_syms]
        exprs = [sp.sympify(e).xreplace(safe) for e in (*rhos, *gammas, *grads)]
        args = [t] + [safe[s] for a in (*comm, *est) for s in states[a]]
        ref.task_fn = _lambdify(args, exprs)
        ref.p = len(rhos)
        ref.n_comm = len(comm_syms)
        ref.rho_max = float(td.rho_max)
        ref.eta = float(td.smoothness)
        idx = []
        for a in comm:
            idx += range(lay.x_offset[a], lay.x_offset[a] + n_of[a])
        for a in est:
            o = lay.estimates[(i, a)]
            idx += range(o, o + n_of[a])
        ref.task_gather = _gather(idx)

    # ---------------------------------------------------------------------------------- evaluation (scalars)
    @staticmethod
    def _combine(ref: _AgentRef, out, check_t: float | None):
        """Smooth minima with the max-shift, funnel error, transformed error and the terms (Section 4).

        ``out`` = (rho_1..rho_p, Gamma_1..Gamma_p, d rho_j / d x_comm row by row) from the lambdified task function.
        """
        p, nc = ref.p, ref.n_comm
        if p == 1:
            rho_hat, g_psi = out[0], out[1]
            grad = out[2:2 + nc]
        else:
            eta = ref.eta
            rho = np.array(out[:p], dtype=float)
            gam = np.array(out[p:2 * p], dtype=float)
            m = rho.min()
            s = np.exp(-eta * (rho - m))          # max-shifted: every exponent <= 0
            total = s.sum()
            rho_hat = float(m - np.log(total) / eta)
            # d smoothmin / d rho_j = softmax weights s_j / sum s
            grad = ((s / total) @ np.array(out[2 * p:2 * p + p * nc], dtype=float).reshape(p, nc)).tolist()
            mg = gam.min()
            g_psi = float(mg - np.log(np.exp(-eta * (gam - mg)).sum()) / eta)
        e = (rho_hat - ref.rho_max) / g_psi
        if -1.0 < e < 0.0:
            eps = math.log(-(e + 1.0) / e)
            jac = -1.0 / (e * (e + 1.0))
        else:
            if check_t is not None:
                raise _Violation(1, check_t, ref.index, -1, e)
            ee = np.float64(e)  # outside the funnel: NaN / inf as numpy gives them (callers silence warnings)
            eps = np.log(-(ee + 1.0) / ee)
            jac = -1.0 / (ee * (ee + 1.0))
        scale = jac * eps / g_psi
        return [v * scale for v in grad], e, rho_hat, g_psi

    def _evaluate(self, t: float, zl: list, wl: list, check: bool):
        """(dz, u, diag, obs) as lists; with ``check`` the funnel tests of the C simulation raise _Violation
        (same order as ``<name>_rhs``: observers in agent order, then tasks, then non-finite derivatives)."""
        dz = [0.0] * self._n_z
        obs = [0.0] * self._n_obs
        n_x = self._n_x
        for ref in self._observers:
            out = ref.obs_fn(t, *ref.obs_gather(zl))
            nh = ref.n_hat
            o = ref.xhat_offset
            dz[o:o + nh] = out[:nh]
            errs = out[nh:]
            obs[o - n_x:o - n_x + nh] = errs
            if check:
                for c, e in enumerate(errs):
                    if not abs(e) < 1.0:
                        raise _Violation(2, t, ref.index, c, e)
        terms = [0.0] * self._n_terms
        diag = []
        combine = self._combine
        for ref in self._tasks:
            out = ref.task_fn(t, *ref.task_gather(zl))
            tt, e, rho_hat, g_psi = combine(ref, out, t if check else None)
            diag += (e, rho_hat, g_psi)
            for dst, src, n in ref.term_dest:
                terms[dst:dst + n] = tt[src:src + n]
        u_all = [0.0] * self._n_u
        for ref in self._order:
            xo, n = ref.x_offset, ref.n
            x = zl[xo:xo + n]
            u = ref.input_fn(*x, *terms[ref.terms_in_start:ref.terms_in_stop])
            u_all[ref.u_offset:ref.u_offset + ref.m] = u
            dz[xo:xo + n] = ref.plant_fn(*x, *u, *wl[xo:xo + n])
        if check and not math.isfinite(sum(dz)):
            for k, v in enumerate(dz):
                if not math.isfinite(v):
                    agent = self._state_agent[k] if k < n_x else self._estimate_agent[k - n_x]
                    raise _Violation(3, t, agent, k, v)
        return dz, u_all, diag, obs

    # ---------------------------------------------------------------------------------- public, per agent
    def _ref(self, i) -> _AgentRef:
        return self.agents[str(i)]

    def observer(self, i, t, xhat, peer_estimates, relayed_states):
        """Agent i's observer (``build_observer`` layout) -> (xhat_dot, observer_error)."""
        ref = self._ref(i)
        if ref.obs_fn is None:
            return np.zeros(0), np.zeros(0)
        args = [*np.ravel(xhat), *np.ravel(peer_estimates), *np.ravel(relayed_states)]
        with np.errstate(all="ignore"):
            out = ref.obs_fn(float(t), *[float(v) for v in args])
        out = np.array(out, dtype=float)
        return out[:ref.n_hat], out[ref.n_hat:]

    def task_terms(self, i, t, x_own, x_neighbors, xhat_task):
        """Agent i's task terms (``build_task`` layout) -> (terms, e, rho_hat, Gamma_psi)."""
        ref = self._ref(i)
        if ref.task_fn is None:
            raise KeyError(f"agent {i} has no task")
        args = [*np.ravel(x_own), *np.ravel(x_neighbors), *np.ravel(xhat_task)]
        with np.errstate(all="ignore"):
            out = ref.task_fn(float(t), *[float(v) for v in args])
            terms, e, rho_hat, g_psi = self._combine(ref, [float(v) for v in out], None)
        return np.array(terms, dtype=float), float(e), float(rho_hat), float(g_psi)

    def input(self, i, x_own, terms_in):
        """u_i = -g_i(x_i)^T sum of the received terms (``build_input`` layout)."""
        ref = self._ref(i)
        return np.array(ref.input_fn(*[float(v) for v in np.ravel(x_own)],
                                     *[float(v) for v in np.ravel(terms_in)]), dtype=float)

    def plant(self, i, x, u, w):
        """x' = f(x) + g(x) u + w (``build_plant`` layout)."""
        ref = self._ref(i)
        vals = [*np.ravel(x), *np.ravel(u), *np.ravel(w)]
        return np.array(ref.plant_fn(*[float(v) for v in vals]), dtype=float)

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
    n_s = steps // save_every + 1
    source = DisturbanceSource(design.problem.disturbance, design.problem.agents, seed=seed % (1 << 64))
    n_diag = 3 * len(lay.tasks)
    t_out = np.zeros(n_s)
    z_out = np.zeros((n_s, lay.n_z))
    u_out = np.zeros((n_s, lay.n_u))
    w_out = np.zeros((n_s, lay.n_w))
    diag_out = np.zeros((n_s, n_diag))
    obs_out = np.zeros((n_s, lay.n_obs))
    z = np.array(initial_state(design), dtype=float)
    evaluate = ref._evaluate
    status, violation_args = 0, None
    saved = 0
    step = 0
    half = 0.5 * dt
    sixth = dt / 6.0

    def stage(tt, zz, ww):
        dz, _u, _d, _o = evaluate(tt, zz.tolist(), ww.tolist(), True)
        return np.array(dz)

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
                dz1, u1, d1, o1 = evaluate(t, z.tolist(), w.tolist(), True)
                k1 = np.array(dz1)
                if step % save_every == 0:
                    t_out[saved] = t
                    z_out[saved] = z
                    u_out[saved] = u1
                    w_out[saved] = w
                    diag_out[saved] = d1
                    obs_out[saved] = o1
                    saved += 1
                if step == steps:
                    break
                if method == "euler":
                    z = z + dt * k1
                elif method == "rk2":
                    w = np.asarray(source(t + half, step, dt), dtype=float)
                    k2 = stage(t + half, z + half * k1, w)
                    z = z + dt * k2
                else:
                    w = np.asarray(source(t + half, step, dt), dtype=float)
                    k2 = stage(t + half, z + half * k1, w)
                    k3 = stage(t + half, z + half * k2, w)
                    w = np.asarray(source(t + dt, step, dt), dtype=float)
                    k4 = stage(t + dt, z + dt * k3, w)
                    z = z + sixth * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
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
    violation = describe_violation(design, status, *violation_args) if status else None
    return _wrap(design, "reference", dt, t_end, steps, step, method, seed, wall, t_out[:saved], z_out[:saved],
                 u_out[:saved], w_out[:saved], diag_out[:saved], obs_out[:saved], STATUS.get(status, "error"),
                 violation)

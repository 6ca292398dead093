"""The JAX peer of the Monte Carlo benchmark: the same closed loop as ``casadi_peer.rk4_step`` (one CasADi SX function
for a whole classic RK4 step of ``stlgen.laws.closed_loop.stacked_rhs``, the same CasADi kernels), translated into
``jax.numpy`` instruction by instruction from its SX algorithm (as ``stlgen.codegen.lanes`` translates it into C),
with the disturbance of the runs computed inside the loop (the uniform SplitMix64 draws of ``stlgen.sim.disturbance``,
held over each step), ``jax.lax.scan`` over the steps and ``jax.jit`` over the whole, float64. Two layouts of the
batch: ``trailing`` (the default, the strongest JAX gets here: no vmap, every array carries the B runs as its
trailing axis, so every SX instruction is one elementwise operation on B doubles) and ``vmap`` (what a user writes
who ``vmap``s the single-run loop over the Monte Carlo runs).

    peer = build_jax_peer(laws, dt, disturbance); z_final = peer(seeds, z0, steps)   # seeds: B, z0: B x n_z
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import casadi as ca
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402


def _f(x):
    return x.astype(jnp.float64)


_UNARY = {
    ca.OP_NEG: jnp.negative, ca.OP_EXP: jnp.exp, ca.OP_LOG: jnp.log, ca.OP_SQRT: jnp.sqrt, ca.OP_SQ: lambda a: a * a,
    ca.OP_TWICE: lambda a: 2.0 * a, ca.OP_SIN: jnp.sin, ca.OP_COS: jnp.cos, ca.OP_TAN: jnp.tan,
    ca.OP_ASIN: jnp.arcsin, ca.OP_ACOS: jnp.arccos, ca.OP_ATAN: jnp.arctan, ca.OP_NOT: lambda a: _f(a == 0),
    ca.OP_FLOOR: jnp.floor, ca.OP_CEIL: jnp.ceil, ca.OP_FABS: jnp.abs, ca.OP_SIGN: jnp.sign,
    ca.OP_INV: lambda a: 1.0 / a, ca.OP_SINH: jnp.sinh, ca.OP_COSH: jnp.cosh, ca.OP_TANH: jnp.tanh,
    ca.OP_ASINH: jnp.arcsinh, ca.OP_ACOSH: jnp.arccosh, ca.OP_ATANH: jnp.arctanh, ca.OP_LOG1P: jnp.log1p,
    ca.OP_EXPM1: jnp.expm1, ca.OP_ERF: jax.scipy.special.erf, ca.OP_ASSIGN: lambda a: a,
}
_BINARY = {
    ca.OP_ADD: jnp.add, ca.OP_SUB: jnp.subtract, ca.OP_MUL: jnp.multiply, ca.OP_DIV: jnp.divide,
    ca.OP_POW: jnp.power, ca.OP_CONSTPOW: jnp.power, ca.OP_LT: lambda a, b: _f(a < b),
    ca.OP_LE: lambda a, b: _f(a <= b), ca.OP_EQ: lambda a, b: _f(a == b), ca.OP_NE: lambda a, b: _f(a != b),
    ca.OP_AND: lambda a, b: _f((a != 0) & (b != 0)), ca.OP_OR: lambda a, b: _f((a != 0) | (b != 0)),
    ca.OP_FMOD: jnp.fmod, ca.OP_COPYSIGN: jnp.copysign, ca.OP_IF_ELSE_ZERO: lambda a, b: jnp.where(a != 0, b, 0.0),
    ca.OP_FMIN: jnp.fmin, ca.OP_FMAX: jnp.fmax, ca.OP_ATAN2: jnp.arctan2, ca.OP_HYPOT: jnp.hypot,
}


def jax_function(f: ca.Function):
    """A pure jax function of dense input vectors (one per input of ``f``) returning ``f``'s dense outputs, built by
    walking ``f``'s SX algorithm: every CasADi instruction becomes the same jax.numpy operation on the same
    operands (no re-derivation; the expressions are CasADi's)."""
    if not f.is_a("SXFunction"):
        raise TypeError(f"jax_function: {f.name()} is not an SX function")
    program = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op not in (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST) and op not in _UNARY and op not in _BINARY:
            raise TypeError(f"jax_function: {f.name()}: CasADi operation {op} has no jax.numpy form here")
        const = f.instruction_constant(k) if op == ca.OP_CONST else None
        program.append((op, tuple(f.instruction_input(k)), tuple(f.instruction_output(k)), const))
    n_out = [f.nnz_out(k) for k in range(f.n_out())]

    def evaluate(*args):
        work: dict[int, object] = {}
        outs = [[jnp.float64(0.0)] * n for n in n_out]
        for op, ins, res, const in program:
            if op == ca.OP_INPUT:
                work[res[0]] = args[ins[0]][ins[1]]
            elif op == ca.OP_OUTPUT:
                outs[res[0]][res[1]] = work[ins[0]]
            elif op == ca.OP_CONST:
                work[res[0]] = jnp.float64(const)
            elif op in _UNARY:
                work[res[0]] = _UNARY[op](work[ins[0]])
            else:
                work[res[0]] = _BINARY[op](work[ins[0]], work[ins[1]])
        return [jnp.stack(jnp.broadcast_arrays(*o)) if o else jnp.zeros(0) for o in outs]

    return evaluate


def _splitmix64(x):
    x = x + jnp.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> jnp.uint64(30))) * jnp.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> jnp.uint64(27))) * jnp.uint64(0x94D049BB133111EB)
    return x ^ (x >> jnp.uint64(31))


def uniform_draw(seed, index, n: int, bound: float):
    """``stlgen.sim.disturbance.uniform_draw`` in jax: component k of hold interval ``index`` is bound (2 u - 1), u the
    top 53 bits of splitmix64(splitmix64(splitmix64(seed) ^ index) ^ k) / 2^53 (uint64 arithmetic wraps). ``seed``:
    one seed (result: n values) or a row of B seeds (result: n x B, the runs as the trailing axis)."""
    base = _splitmix64(_splitmix64(seed) ^ index.astype(jnp.uint64))
    k = jnp.arange(n, dtype=jnp.uint64)
    r = _splitmix64(base[None, :] ^ k[:, None]) if jnp.ndim(seed) else _splitmix64(base ^ k)
    return bound * (2.0 * ((r >> jnp.uint64(11)).astype(jnp.float64) * 2.0**-53) - 1.0)


@dataclass(frozen=True)
class JaxPeer:
    """The jitted loop: ``peer(seeds[B], z0[B, n_z], steps)`` -> z after ``steps`` RK4 steps [B, n_z], or
    with ``save_every``, z after every ``save_every`` steps [B, steps // save_every, n_z]."""

    batched: Callable
    save_every: int | None

    def arguments(self, seeds, z0) -> tuple:
        return jnp.asarray(np.asarray(seeds, dtype=np.uint64)), jnp.asarray(np.asarray(z0, dtype=float))

    def lower(self, seeds, z0, steps: int):
        """``jax.jit``'s lowering for these shapes (``.compile()`` it to time the compile apart)."""
        return self.batched.lower(*self.arguments(seeds, z0), int(steps))

    def __call__(self, seeds, z0, steps: int):
        if self.save_every is not None and steps % self.save_every:
            raise ValueError(f"steps = {steps} is not a multiple of save_every = {self.save_every}")
        return self.batched(*self.arguments(seeds, z0), int(steps))


def build_jax_peer(laws, dt: float, disturbance, *, save_every: int | None = None,
                   layout: str = "trailing") -> JaxPeer:
    """The JAX peer of ``laws`` at step ``dt``. Run b draws the disturbance of seed b as the C simulation does
    (``disturbance``: the spec's, kind ``uniform`` held over each step, or ``none``), t = step * dt."""
    from casadi_peer import rk4_step

    if disturbance.kind not in ("uniform", "none") or (disturbance.kind == "uniform" and disturbance.hold is not None):
        raise ValueError(f"the JAX peer draws uniform disturbances held over each step only, not {disturbance}")
    step = rk4_step(laws, dt)
    step_fn, n_w = jax_function(step), step.nnz_in(2)

    def one_step(seed, z, s):
        t = s.astype(jnp.float64) * dt
        # hold: null, so the draw's index is the step (stlgen.sim.disturbance.hold_index)
        w = jnp.zeros(n_w) if disturbance.kind == "none" else uniform_draw(seed, s, n_w, disturbance.bound)
        return step_fn(z, jnp.reshape(t, (1,)), w)[0]

    def one_run(seed, z0, steps: int):
        def body(z, s):
            return one_step(seed, z, s), None

        if save_every is None:
            z, _ = jax.lax.scan(body, z0, jnp.arange(steps, dtype=jnp.int64))
            return z

        def block(z, k):
            z, _ = jax.lax.scan(body, z, k * save_every + jnp.arange(save_every, dtype=jnp.int64))
            return z, z

        _, zs = jax.lax.scan(block, z0, jnp.arange(steps // save_every, dtype=jnp.int64))
        return zs

    if layout == "vmap":
        return JaxPeer(jax.jit(jax.vmap(one_run, in_axes=(0, 0, None)), static_argnums=2), save_every)
    if layout != "trailing":
        raise ValueError(f"layout {layout!r}: 'trailing' or 'vmap'")

    def trailing(seeds, z0, steps: int):   # B x n_z in and out; inside, every array has the runs as its last axis
        out = one_run(seeds, z0.T, steps)
        return out.T if save_every is None else jnp.transpose(out, (2, 0, 1))

    return JaxPeer(jax.jit(trailing, static_argnums=2), save_every)


def stlgen_states(results, layout) -> np.ndarray:
    """z of each saved sample of each stlgen run [runs, samples, n_z], in the closed loop's order (true states, then
    every estimate)."""
    parts = sorted([(layout.x_offset[a], "x", a) for a in layout.agents]
                   + [(off, "xhat", k) for k, off in layout.estimates.items()])
    return np.stack([np.concatenate([getattr(r, kind)[key] for _off, kind, key in parts], axis=1) for r in results])


def trajectory_difference(compiled, seeds, steps: int, save_every: int) -> dict:
    """max |z_JAX - z_stlgen| over every ``save_every``-th step of ``steps``, per run of ``seeds``, against each
    build of ``compiled`` ({name: stlgen.pipeline.Compiled}, one structure), with the JAX peer of the first."""
    from stlgen.laws.layout import initial_state
    from stlgen.sim.compiled import run_compiled_batch

    first = next(iter(compiled.values()))
    design, dt = first.design, first.design.problem.simulation.dt
    peer = build_jax_peer(first.laws, dt, design.problem.disturbance, save_every=save_every)
    z_jax = np.asarray(peer(seeds, np.stack([initial_state(design)] * len(seeds)), steps))
    out = {}
    for name, comp in compiled.items():
        res = run_compiled_batch(design, comp.built, seeds, t_end=steps * dt, save_every=save_every)
        if any(r.steps_done != steps for r in res):
            raise RuntimeError(f"{name}: a run stopped before step {steps}: {[r.violation for r in res]}")
        out[name] = float(np.max(np.abs(stlgen_states(res, comp.code.layout)[:, 1:] - z_jax)))
    return out

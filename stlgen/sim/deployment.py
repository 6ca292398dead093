"""The deployment run (``<name>_deploy.c``, :mod:`stlgen.codegen.targets.deploy`): every agent's own code over the
simulated network of :mod:`stlgen.sim.network` (docs/network.md, "The network in simulation"), whose messages are
the agents' packets (the message protocol of ``<name>_protocol.h``), with the faults of :mod:`stlgen.sim.faults`
injected for the tests."""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np

from stlgen.build.compile import BuiltModule
from stlgen.codegen.protocol import STATUSES, run_time_limits
from stlgen.design.assembly import Design
from stlgen.errors import RunSettingsError, SimulationError
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import initial_state
from stlgen.limits import MAX_STEPS, check_exchange_period, check_run_memory
from stlgen.problem.network import Network
from stlgen.sim.compiled import _parameter_rows, _saved_arrays
from stlgen.sim.faults import Fault, deploy_status, describe_agent_status, fault_table, status_counts
from stlgen.sim.network import network_arrays
from stlgen.sim.result import SimulationResult, wrap_result
from stlgen.sim.settings import run_settings


def run_deployment(design: Design, built: BuiltModule, *, exchange_period: float | None = None,
                   dt: float | None = None, t_end: float | None = None, save_every: int | None = None,
                   seed: int | None = None, parameters: "SystemLaws | None" = None,
                   network: Network | None = None, loss_pattern: str = "bernoulli",
                   clock_offsets: tuple[float, ...] | None = None,
                   faults: Sequence[Fault] | None = None) -> SimulationResult:
    """Sampled-data run of the deployment: every agent's own ``_step`` once per control period h, its outbox sent
    over the network every exchange period T (delays, losses, reordering, clock offsets: :mod:`stlgen.sim.network`),
    the last accepted message of each link held, u held over a period, plants integrated by RK4 with step dt (the
    harness of :mod:`stlgen.codegen.targets.deploy`, compiled in the code's precision). ``network``: the network
    to run (default: the problem's; without one, an ideal network at ``exchange_period``, default dt); its messages
    are the agents' packets, which each receiver's ``_receive`` accepts or refuses. ``save_every`` counts plant
    steps, as in :func:`run_compiled`, and is rounded to whole control periods. ``faults``: (kind, agent, first
    control period, periods) to inject (:mod:`stlgen.sim.faults`); the result's ``deployment["statuses"]`` counts
    every agent's statuses by name."""
    dt, t_end, save_every, _method, seed = run_settings(design, dt, t_end, save_every, None, seed)
    net = _deployment_network(design, network, exchange_period, dt)
    period, period_steps = _control_period(net, dt)
    periods = int(round(t_end / period))
    save_periods = max(1, int(round(save_every / period_steps)))
    lay = built.code.layout
    check_run_memory(periods * period_steps, save_periods * period_steps,
                     1 + lay.n_z + lay.n_u + lay.n_w + 3 * len(lay.tasks) + lay.n_obs)
    ffi, lib = built.ffi, built.lib
    p = built.code.cname
    arrays = network_arrays(net, deploy_links(design), design.problem.agent_ids, loss_pattern=loss_pattern,
                            offsets=clock_offsets)
    check_clock_slack(design, arrays.clock_offsets)
    z0 = np.ascontiguousarray(initial_state(design), dtype=float)
    t, z, u, w, diag, obs = _saved_arrays(lay, periods // save_periods + 1)
    out = ffi.new(f"{p}_deploy_outcome *")
    keep = _parameter_rows(parameters)  # kept alive over the call
    obs_p, task_p = (ffi.cast("double *", ffi.from_buffer(a)) if a is not None else ffi.NULL for a in keep)

    def ptr(a, kind="double"):
        return ffi.cast(f"{kind} *", ffi.from_buffer(a))

    c_net, burst = _network_struct(ffi, p, arrays)  # burst: kept alive over the call
    ids = design.problem.agent_ids
    table = fault_table(ffi, ids, p, faults or ())
    counts = np.zeros(len(ids) * len(STATUSES), dtype=np.int64)
    start = time.perf_counter()
    getattr(lib, f"{p}_deploy_faults")(dt, periods, period_steps, save_periods, seed % (1 << 64), ptr(z0), obs_p,
                                       task_p, c_net, ptr(t), ptr(z), ptr(u), ptr(w), ptr(diag), ptr(obs), out,
                                       table, len(faults or ()), ffi.cast("long *", ffi.from_buffer(counts)))
    wall = time.perf_counter() - start
    saved = int(out.saved)
    status = int(out.status)
    if status == len(STATUSES):
        raise SimulationError(f"the deployment harness refused the run (bad arguments or more than {arrays.slots} "
                              "messages in flight on a link)")
    violation = describe_agent_status(design, status, out.t, out.agent, out.index, out.value)
    result = wrap_result(design, f"deploy-{built.code.precision}", dt, t_end, periods * period_steps, int(out.step),
                   "rk4", seed, wall, t[:saved], z[:saved], u[:saved], w[:saved], diag[:saved, :3 * len(lay.tasks)],
                   obs[:saved, :lay.n_obs], deploy_status(status), violation)
    return dataclasses.replace(result, extra={**result.extra}, deployment=_deployment_record(
        net, period, dt, built.code.precision, loss_pattern, arrays.clock_offsets, status_counts(counts, ids), out))


def _deployment_network(design: Design, network: Network | None, exchange_period: float | None,
                        dt: float) -> Network:
    """The network a deployment runs: ``network``, else the problem's, else an ideal one; at ``exchange_period``
    when given, else at its own period (the ideal one at dt)."""
    net = network if network is not None else design.problem.network
    if exchange_period is not None:
        given = check_exchange_period(exchange_period)
        net = net.with_period(given) if net is not None else Network(given)
    if net is None:
        net = Network(exchange_period=dt)
    return net


def _control_period(net: Network, dt: float) -> tuple[float, int]:
    """The control period h in seconds and in plant steps of dt (a positive whole multiple of dt)."""
    period = float(net.control_period or net.exchange_period)
    if not period / dt <= MAX_STEPS:
        raise RunSettingsError(f"control period {period:g} s is more than {MAX_STEPS:.0e} steps of dt = {dt:g} s")
    period_steps = int(round(period / dt))
    if not (period > 0 and period_steps >= 1 and abs(period_steps * dt - period) <= 1e-9 * period):
        raise SimulationError(f"control period {period:g} s must be a positive whole multiple of dt = {dt:g} s")
    return period, period_steps


def _network_struct(ffi, p: str, arrays):
    """The harness's ``<p>_network`` struct of the simulated network's arrays, and the links' burst lengths as C
    longs, which it points into (to be kept alive as long as the struct is used)."""

    def ptr(a, kind="double"):
        return ffi.cast(f"{kind} *", ffi.from_buffer(a))

    burst = np.ascontiguousarray(arrays.link_burst, dtype=np.dtype(f"i{ffi.sizeof('long')}"))
    c_net = ffi.new(f"{p}_network *", {
        "exchange_every": arrays.exchange_every, "delay_kind": arrays.delay_kind, "loss_kind": arrays.loss_kind,
        "seed": arrays.seed, "slots": arrays.slots,
        "link_delay": ptr(arrays.link_delay) if arrays.link_delay.size else ffi.NULL,
        "link_loss": ptr(arrays.link_loss) if arrays.link_loss.size else ffi.NULL,
        "link_burst": ptr(burst, "long") if burst.size else ffi.NULL,
        "clock_offsets": ptr(arrays.clock_offsets), "stale_periods": arrays.stale_periods})
    return c_net, burst


def _deployment_record(net: Network, period: float, dt: float, precision: str, loss_pattern: str,
                       clock_offsets: np.ndarray, statuses: dict, out) -> dict:
    """The result's ``deployment``: the periods, integrators and precision, the network run, every agent's
    statuses and the messages' counts (``out``: the harness's outcome)."""
    return {
        "exchange_period": net.exchange_period, "control_period": period, "plant_integrator": "rk4",
        "plant_dt": dt, "observer_integrator": "euler (each agent, over the control period)",
        "precision": precision, "network": {**net.as_dict(), "loss_pattern": loss_pattern,
                                            "clock_offsets": [float(v) for v in clock_offsets]},
        "message_rounds_per_period": 1, "statuses": statuses,
        "messages": {"sent": int(out.sent), "lost": int(out.lost), "delivered": int(out.delivered),
                     "stale_discarded": int(out.stale), "refused": int(out.refused),
                     "max_age": float(out.max_age)}}


def check_clock_slack(design: Design, offsets: np.ndarray) -> None:
    """The agents' receive check admits a relayed state's stamp (its sender's clock) ahead of the relaying packet's
    stamp by at most the clocks' largest difference they were generated for (2 c of the spec's ``network:``
    section, :func:`stlgen.codegen.protocol.run_time_limits`); clocks further apart would have every relayed state
    refused as corrupt, so such a run is refused here, by name."""
    spread = float(np.max(offsets) - np.min(offsets)) if offsets.size else 0.0
    slack = run_time_limits(design)[1]
    if spread > slack * (1 + 1e-9) + 1e-15:
        raise SimulationError(f"clock offsets {spread:g} s apart: the agents were generated for clocks at most "
                              f"{slack:g} s apart (network: clock_offset {slack / 2:g} s of the spec), so they would "
                              "refuse every relayed state; generate them for this network's clock_offset")


def deploy_links(design: Design) -> list[tuple[str, str]]:
    """(sender, receiver) of every directed link of the harness, in its order: per receiver, the communication
    neighbours whose packets it hears, in agent order (:func:`stlgen.codegen.targets.deploy.network_links`)."""
    index = design.problem.agent_index
    out = []
    for a in design.problem.agent_ids:
        senders = design.analysis.comm_neighbours_excl(a)
        out += [(s, a) for s in sorted(senders, key=index.__getitem__)]
    return out

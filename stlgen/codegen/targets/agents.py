"""The per-agent target: agent_<id>.c/.h, a self-contained controller that uses only what the agent can know (its
state, its neighbours' messages, its own estimates), with its runtime parameters and message layout."""
from __future__ import annotations

from typing import Mapping

from stlgen.codegen.c_text import (
    REAL_TYPES,
    c_comment,
    to_single,
)
from stlgen.codegen.messages import message_plan
from stlgen.codegen.protocol import agent_protocol, as_real, design_hash, protocol_context, seal
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import task_roles


def _render_agents(env, pre, laws: SystemLaws, cname: str, aname: Mapping[str, str], kc_of,
                   files: dict[str, str], precision: str = "double") -> tuple[dict[str, str], list[str]]:
    """agent_<id>.c/.h of every agent; returns the agents' C prefixes and their source files."""

    problem = laws.design.problem
    plan = message_plan(laws.design)
    real = REAL_TYPES[precision]
    post = to_single if precision == "single" else (lambda text: text)
    prefixes: dict[str, str] = {}
    agent_sources: list[str] = []
    contexts = {}
    for al in laws.agents:
        ctx = _agent_context(laws.design, al, f"{cname}_agent_{aname[al.agent]}", aname[al.agent], kc_of, precision)
        ctx.update(_runtime_context(laws.design, plan[al.agent], ctx, precision))
        contexts[al.agent] = ctx
    numbers = {a: _certified_numbers(c) for a, c in contexts.items()}
    design_hex = design_hash(problem.name, numbers)
    files[f"{cname}_protocol.h"] = post(env.get_template("agent.protocol.h.j2").render(
        preamble=pre, R=real, precision=precision, problem_display=c_comment(problem.name),
        **protocol_context(laws.design, plan, cname, aname, design_hex, precision)))
    for al in laws.agents:
        a = al.agent
        ctx = contexts[a]
        prefix = ctx["prefix"]
        prefixes[a] = prefix
        proto = agent_protocol(laws.design, plan, a, precision)
        proto["params_check"] = seal(proto, numbers[a], design_hex, precision)
        ctx.update(proto=proto, cprefix=cname, cmacro=cname.upper())
        files[f"agent_{aname[a]}.h"] = post(env.get_template("agent.h.j2").render(
            preamble=pre, a=ctx, R=real, problem_display=c_comment(problem.name), status="STLGEN"))
        files[f"agent_{aname[a]}.c"] = post(env.get_template("agent.c.j2").render(preamble=pre, a=ctx, R=real))
        agent_sources.append(f"agent_{aname[a]}.c")
    return prefixes, agent_sources


def _certified_numbers(ctx: dict) -> list[float]:
    """xhat0, observer_p, task_p of one agent as its DEFAULT_PARAMS holds them (the padded one-number arrays)."""
    return [*ctx["xhat0"], *(ctx["observer_params"] or [0.0]), *(ctx["task_params"] or [0.0])]


def _runtime_context(design, msg, ctx: dict, precision: str) -> dict:
    """What the runtime API (state, params, inbox, outbox, step) of one agent needs from the message plan."""
    problem = design.problem
    a = msg.agent
    xhat0 = as_real([v for r in design.analysis.estimates[a] for v in problem.initial_estimate(a, r)], precision)
    what = {"states": "state of agent {about}", "peer_estimates": "its estimate of agent {about}",
            "relayed_states": "state of agent {about} relayed", "terms": "task term of agent {about}"}
    copies = [{"field": c.field, "offset": c.offset, "n": c.n, "sender": c_comment(c.sender),
               "source_field": c.source_field, "source_offset": c.source_offset,
               "what": what[c.field].format(about=c_comment(c.about))} for c in msg.copies]
    outbox_terms = [dict(e, offset=e["offset"] - ctx["n"]) for e in ctx["terms_out_layout"][1:]]
    return {
        "precision": precision, "msg": msg, "copies": copies, "outbox_terms": outbox_terms,
        "spec_dt": f"{problem.simulation.dt:g}",
        "xhat0": xhat0 or [0.0],
        "dim": {"states": max(msg.n_states_in, 1), "peer": max(msg.n_peer, 1), "relay": max(msg.n_relay_in, 1),
                "terms_in": max(msg.n_terms_in, 1), "terms_out": max(msg.n_terms_out, 1),
                "xhat": max(ctx["n_xhat"], 1), "observer_p": max(len(ctx["observer_params"]), 1),
                "task_p": max(len(ctx["task_params"]), 1), "terms_all": max(ctx["n_terms_in"], 1)},
    }


def _agent_context(design, al, prefix: str, cid: str, kc_of, precision: str = "double") -> dict:
    problem, an = design.problem, design.analysis
    a = al.agent
    n_of = {b.id: b.n for b in problem.agents}
    est, off = [], 0
    own_off = {}
    for r in an.estimates[a]:
        est.append({"about": c_comment(r), "offset": off, "n": n_of[r]})
        own_off[r] = off
        off += n_of[r]
    peers, relays, po, qo = [], [], 0, 0
    for r in an.estimates[a]:
        inp = an.estimator_inputs[(a, r)]
        for peer in inp.peers:
            peers.append({"sender": c_comment(peer), "about": c_comment(r), "offset": po, "n": n_of[r]})
            po += n_of[r]
        for relay in inp.relays:
            relays.append({"sender": c_comment(relay), "about": c_comment(r), "offset": qo, "n": n_of[r]})
            qo += n_of[r]
    nb, tout, tidx = [], [], []
    if al.task is not None:
        comm, est_task = task_roles(design, a)
        o = 0
        for b in comm[1:]:
            nb.append({"about": c_comment(b), "offset": o, "n": n_of[b]})
            o += n_of[b]
        o = 0
        for b in comm:
            tout.append({"about": c_comment(b), "offset": o, "n": n_of[b]})
            o += n_of[b]
        for r in est_task:
            tidx += [own_off[r] + c for c in range(n_of[r])]
    tin, o = [], 0
    for s in an.term_sources[a]:
        tin.append({"about": c_comment(s), "offset": o, "n": n_of[a]})
        o += n_of[a]
    obs_kc, task_kc, in_kc = kc_of(al.observer), kc_of(al.task), kc_of(al.input)
    return {
        "display": c_comment(a), "prefix": prefix, "macro": prefix.upper(), "header": f"agent_{cid}.h",
        "pad": " " * max(len(prefix) - 2, 0),
        "n": n_of[a], "m": problem.agent(a).m, "n_xhat": off, "n_peer": po, "n_relay": qo,
        "n_nb": sum(e["n"] for e in nb), "n_terms_out": sum(e["n"] for e in tout), "n_terms_in": o,
        "work": {"observer": obs_kc.work if obs_kc else 0, "task": task_kc.work if task_kc else 0,
                 "input": in_kc.work},
        "comm_display": ", ".join(c_comment(b) for b in an.comm_neighbours_excl(a)) or "none",
        "khop_display": ", ".join(c_comment(r) for r in an.estimates[a]) or "none",
        "sources_display": ", ".join(c_comment(s) for s in an.term_sources[a]) or "none",
        "estimated_display": ", ".join(c_comment(r) for r in an.estimated_in_task[a]),
        "estimates": est, "peer_layout": peers, "relay_layout": relays, "neighbor_layout": nb,
        "terms_out_layout": tout, "terms_in_layout": tin, "task_estimate_index": tidx,
        "observer": {"symbol": obs_kc.symbol} if obs_kc else None,
        "task": {"symbol": task_kc.symbol} if task_kc else None,
        "input": {"symbol": in_kc.symbol},
        "observer_params": as_real(al.observer_params, precision),
        "task_params": as_real(al.task_params, precision),
        "kernel_headers": sorted(f"{kc.file_stem}.h" for kc in (obs_kc, task_kc, in_kc) if kc is not None),
    }

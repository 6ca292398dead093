"""The deployment harness (``<name>_deploy.c/.h``): a host C program that links every agent's own file (the code a
microcontroller runs) with the plants and a network of directed links between them (delays, losses, reordering,
clock offsets; docs/network.md, "The network in simulation") whose messages in flight are the agents' packets (the
message protocol of ``<name>_protocol.h``: the network decides when and whether a packet arrives, the receiver's
``_receive`` whether it accepts it), and injects faults into the packets for the tests.

Sampled-data: the agents run their ``_step`` once per control period h = period_steps dt with the last accepted
message of each link held (zero-order hold), u is held over the period and the plants (eq. (agent's dynamic)) are
integrated in double by RK4 with step dt. So the firmware and the simulation of the deployment are the same code.
"""
from __future__ import annotations

from stlgen.codegen.c_text import REAL_TYPES, c_comment
from stlgen.codegen.messages import message_plan
from stlgen.codegen.protocol import FAULTS
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import make_layout


def network_links(agents: list[dict]) -> list[dict]:
    """The directed links of the network: (sender, receiver) for every communication neighbour whose packets a
    receiver hears, in receiver order then sender order (the order of the C tables LINK_SENDER/RECEIVER and of
    :func:`stlgen.sim.deployment.deploy_links`)."""
    links: list[dict] = []
    for g in agents:
        for sender in sorted(g["senders"]):
            links.append({"index": len(links), "sender_k": sender, "receiver_k": g["k"]})
    return links


def harness_agents(laws: SystemLaws, aname, prefixes, plant_symbol) -> list[dict]:
    """Every agent's part of the deployment's template context, for the harness and for the board model's closed
    loop (:mod:`stlgen.firmware.project`): sizes, offsets in x, u and z, parameter-table offsets, its plant
    kernel's symbol and the indices of the agents it hears."""
    design = laws.design
    problem = design.problem
    layout = make_layout(design)
    plan = message_plan(design)
    index = problem.agent_index
    agents, obs_off, task_off, task_index = [], 0, 0, 0
    for al in laws.agents:
        a = al.agent
        ag = problem.agent(a)
        msg = plan[a]
        agents.append({
            "k": index[a], "prefix": prefixes[a], "header": f"agent_{aname[a]}.h", "n": ag.n, "m": ag.m,
            "x_offset": layout.x_offset[a], "u_offset": layout.u_offset[a], "xhat_offset": layout.xhat_offset[a],
            "n_xhat": msg.n_estimates, "n_observer_p": len(al.observer_params), "n_task_p": len(al.task_params),
            "observer_p_offset": obs_off, "task_p_offset": task_off,
            "task_index": task_index if al.task is not None else None,
            "plant": plant_symbol(al),
            "senders": [index[b] for b in design.analysis.comm_neighbours_excl(a)],
        })
        obs_off += len(al.observer_params)
        task_off += len(al.task_params)
        task_index += al.task is not None
    return agents


def render_harness(env, pre: str, laws: SystemLaws, cname: str, aname, prefixes, kc_of, dctx: dict, ddoc: str,
                   precision: str, files: dict[str, str]) -> tuple[str, ...]:
    """Render ``<cname>_deploy.c/.h`` into ``files``; returns the harness's own source files."""

    design = laws.design
    problem = design.problem
    layout = make_layout(design)
    index = problem.agent_index
    agents = harness_agents(laws, aname, prefixes, lambda al: kc_of(al.plant).symbol)
    links = network_links(agents)
    n_obs = layout.n_z - layout.n_x
    sizes = {"n_z": layout.n_z, "n_x": layout.n_x, "n_u": layout.n_u, "n_tasks": len(layout.tasks), "n_obs": n_obs}
    macro = cname.upper()
    header = f"{cname}_deploy.h"
    kernel_headers = sorted({f"{kc_of(al.plant).file_stem}.h" for al in laws.agents}
                            | ({"kernel_disturbance.h"} if dctx["kernel"] else set()))
    state_agent = [index[a] for a in layout.agents for _ in range(problem.agent(a).n)]
    common = {"preamble": pre, "prefix": cname, "macro": macro, "sizes": sizes, "precision": precision,
              "problem_display": c_comment(problem.name)}
    files[header] = env.get_template("deploy.h.j2").render(**common, faults=FAULTS, n_links=len(links))
    files[f"{cname}_deploy.c"] = env.get_template("deploy.c.j2").render(
        **common, header=header, agents=agents, kernel_headers=kernel_headers, R=REAL_TYPES[precision],
        max_n=max(a["n"] for a in agents), max_m=max(max(a["m"] for a in agents), 1), disturbance=dctx,
        disturbance_doc=ddoc, state_agent=state_agent, links=links)
    return (f"{cname}_deploy.c",)

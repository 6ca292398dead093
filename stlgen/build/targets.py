"""What each build target compiles and declares: its sources, the header the cffi wrapper includes and the C
declarations the wrapper exports (the simulation, the per-agent embedded functions, the deployment harness)."""
from __future__ import annotations

from stlgen.codegen.c_text import REAL_TYPES
from stlgen.codegen.generate import GeneratedCode
from stlgen.errors import BuildError

__all__ = ["agents_cdef", "deploy_cdef", "sim_cdef", "target_parts"]


def sim_cdef(code: GeneratedCode) -> str:
    p = code.cname
    return f"""
typedef struct {{ int status; long step; double t; int agent; int index; double value; long saved; }} {p}_outcome;
int {p}_simulate(double dt, long steps, long save_every, int method, unsigned long long seed,
                 const double *z0, double *t_out, double *z_out, double *u_out, double *w_out,
                 double *diag_out, double *obs_out, const double *observer_p, const double *task_p,
                 double *work, {p}_outcome *outcome);
int {p}_rhs(double t, const double *z, const double *w, double *dz, double *u, double *diag,
            double *obs, const double *observer_p, const double *task_p, double *work, {p}_outcome *outcome);
void {p}_disturbance(double t, long step, double dt, unsigned long long seed, double *w);
int {p}_simulate_batch(long runs, double dt, long steps, long save_every, int method,
                       const unsigned long long *seeds, const double *z0, double *t_out, double *z_out,
                       double *u_out, double *w_out, double *diag_out, double *obs_out,
                       const double *observer_p, const double *task_p, double *work, {p}_outcome *outcomes);
long {p}_batch_work_size(long runs);
"""


def agents_cdef(code: GeneratedCode) -> str:
    """The pure per-agent functions (observer, task terms, input) in the code's precision."""

    r = REAL_TYPES[code.precision]
    lines = []
    for agent, prefix in code.agent_prefixes.items():
        h = code.files[f"agent_{code.manifest['agents'][agent]['c_name']}.h"]
        if f"{prefix}_observer(" in h:
            lines.append(f"int {prefix}_observer({r} t, const {r} *xhat, const {r} *peer_estimates, "
                         f"const {r} *relayed_states, const {r} *observer_p, {r} *xhat_dot, {r} *observer_error);")
        if f"{prefix}_task_terms(" in h:
            lines.append(f"int {prefix}_task_terms({r} t, const {r} *x_own, const {r} *x_neighbors, "
                         f"const {r} *xhat, const {r} *task_p, {r} *terms, {r} *diagnostics);")
        lines.append(f"int {prefix}_input(const {r} *x_own, const {r} *terms_in, {r} *u);")
    return "\n".join(lines)


def deploy_cdef(code: GeneratedCode) -> str:
    p = code.cname
    return f"""
typedef struct {{ int status; long step; double t; int agent; int index; double value; long saved;
    double max_age; long sent; long lost; long delivered; long stale; long refused; }} {p}_deploy_outcome;
typedef struct {{ long exchange_every; int delay_kind; int loss_kind; unsigned long long seed; long slots;
    const double *link_delay; const double *link_loss; const long *link_burst; const double *clock_offsets;
    double stale_periods; }} {p}_network;
int {p}_deploy(double dt, long periods, long period_steps, long save_every, unsigned long long seed,
               const double *z0, const double *observer_p, const double *task_p, const {p}_network *net,
               double *t_out, double *z_out, double *u_out, double *w_out, double *diag_out, double *obs_out,
               {p}_deploy_outcome *outcome);
typedef struct {{ int kind; int agent; long period; long count; }} {p}_deploy_fault;
int {p}_deploy_faults(double dt, long periods, long period_steps, long save_every, unsigned long long seed,
               const double *z0, const double *observer_p, const double *task_p, const {p}_network *net, double *t_out,
               double *z_out, double *u_out, double *w_out, double *diag_out, double *obs_out,
               {p}_deploy_outcome *outcome, const {p}_deploy_fault *faults, int n_faults, long *counts);
"""


def target_parts(code: GeneratedCode, target: str) -> tuple[tuple[str, ...], str, str]:
    """``(sources, include, cdef)`` of ``target`` ("sim", "agents" or "deploy") for ``code``."""
    if target == "sim":
        if not code.sim_sources:
            raise BuildError(f"the {code.precision}-precision code has no Runge-Kutta simulation (double only); "
                             "build the deployment harness (target 'deploy') instead")
        return code.sim_sources, f'#include "{code.sim_header}"\n', sim_cdef(code)
    if target == "deploy":
        if not code.deploy_sources:
            raise BuildError("the generated code has no deployment harness (generated with embedded=False)")
        return code.deploy_sources, f'#include "{code.deploy_header}"\n', deploy_cdef(code)
    if target == "agents":
        if not code.agent_prefixes:
            raise BuildError("the generated code has no per-agent files (generated with embedded=False)")
        headers = [p for p in sorted(code.files) if p.startswith("agent_") and p.endswith(".h")]
        include = "".join(f'#include "{p}"\n' for p in headers)
        return code.agent_sources, include, agents_cdef(code)
    raise BuildError(f"unknown build target {target!r}")

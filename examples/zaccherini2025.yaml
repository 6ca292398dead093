# The case study of Zaccherini, Liu & Dimarogonas, "Observer-based Control of Multi-agent Systems under STL
# Specifications", Section 5 (Simulation). Load it with `stlgen.spec.load_spec("examples/zaccherini2025.yaml")`.
# The format is documented in docs/spec-format.md.
name: zaccherini2025

# Section 5: every agent behaves as  x_i' = f(x_i) + g(x_i) u_i + w_i(t)  (eq. (agent's dynamic)), with
# x_i = [x_{i,1}, x_{i,2}] (here named p1, p2) and u_i in R^2.
models:
  paper:
    state: [p1, p2]
    input: 2
    # f(x_i) = [x_{i,1} + 2 x_{i,2} + 0.6 arctan(x_{i,1}) + 0.3 tanh(0.8 x_{i,2}),
    #           3 x_{i,1} + 4 x_{i,2} + 0.5 sin(0.7 x_{i,1} + 0.2 x_{i,2}) + 0.4 arctan(0.5 x_{i,2})]
    f:
      - "p1 + 2*p2 + 0.6*atan(p1) + 0.3*tanh(0.8*p2)"
      - "3*p1 + 4*p2 + 0.5*sin(0.7*p1 + 0.2*p2) + 0.4*atan(0.5*p2)"
    # g(x_i) = [[cos(0.5 x_{i,2}), -sin(0.5 x_{i,2})], [sin(0.5 x_{i,2}), cos(0.5 x_{i,2})]]
    g:
      - ["cos(0.5*p2)", "-sin(0.5*p2)"]
      - ["sin(0.5*p2)", "cos(0.5*p2)"]

# N = 5 agents and their STL tasks phi_1 .. phi_5, as printed in Section 5. The initial states are not given in
# the paper (only drawn in Fig. 2(a)); these are chosen so that the initialization assumptions can hold.
agents:
  - id: 1
    model: paper
    initial_state: [-4.0, 5.0]
    # phi_1: reach the disc of radius 7 around [0, 2] and stay close to agents 2 and 3
    task: "G[1,2]( norm(x[1] - [0, 2]) <= 7 & norm(x[1] - x[2])^2 <= 26.75 & norm(x[1] - x[3])^2 <= 70.05 )"
  - id: 2
    model: paper
    initial_state: [-6.0, -2.0]
    # phi_2: close to agent 3 (a neighbour) and to agents 4 and 5, which agent 2 does not hear: x_4, x_5 are
    # estimated by the k-hop observer (k = 3) and the funnel of phi_2 is tightened as in Example 1
    task: "G[1,2]( norm(x[2] - x[3])^2 <= 26.75 & norm(x[2] - x[4])^2 <= 70.05 & norm(x[2] - x[5])^2 <= 70.05 )"
  - id: 3
    model: paper
    initial_state: [0.0, -5.0]
    # phi_3: reach the disc around [-1.175, -1.618]
    task: "G[1,2]( norm(x[3] - [-1.175, -1.618])^2 <= 7 )"
  - id: 4
    model: paper
    initial_state: [6.0, -3.0]
    # phi_4: close to agent 5
    task: "G[1,2]( norm(x[4] - x[5])^2 <= 26.75 )"
  - id: 5
    model: paper
    initial_state: [5.0, 4.0]
    # phi_5: reach the disc around [1.9, 0.618]
    task: "G[1,2]( norm(x[5] - [1.9, 0.618])^2 <= 7 )"

# The communication graph G_C (Fig. 1, solid lines). The figure is missing from the text; these edges satisfy
# every stated fact: clusters V_1 = {1, 2, 3} and V_2 = {4, 5}, agent 2 hears neither 4 nor 5, and k = 3.
communication: [[1, 2], [1, 3], [2, 3], [3, 4], [4, 5]]

# x_hat_r^i(0): the paper's k-hop sets give ten estimators; only agent 2's estimates of 4 and 5 enter a task, so
# by default (design: observer_scope: task) stlgen runs the observers of agents 4 and 5 only, by all their 3-hop
# estimators (1, 2 for agent 4; 1, 2, 3 for agent 5), which the consensus couples; `observer_scope: all` runs all
# ten. Each estimate starts 0.5 away from the truth (in a different direction). The observer's initial
# funnel rho_r^i(0) is set from these (Assumption 9). The k-hop PPSO's gain is 1/rho: at decay 10 a run follows
# rho(0) = 3.9 (estimates 1.0 off) but not 5.9 (1.5 off), see docs/numerics.md, "Observer speed", so initial
# estimates that start far from the truth need a slower observer.
initial_estimates:
  default: own
  explicit:
    - {estimator: 1, estimated: 4, value: [6.46, -2.81]}
    - {estimator: 1, estimated: 5, value: [4.94, 4.5]}
    - {estimator: 2, estimated: 4, value: [5.51, -2.93]}
    - {estimator: 2, estimated: 5, value: [4.8, 3.54]}
    - {estimator: 3, estimated: 5, value: [5.39, 3.68]}
    - {estimator: 4, estimated: 1, value: [-3.59, 5.29]}
    - {estimator: 4, estimated: 2, value: [-6.17, -1.53]}
    - {estimator: 5, estimated: 1, value: [-4.5, 4.96]}
    - {estimator: 5, estimated: 2, value: [-6.1, -2.49]}
    - {estimator: 5, estimated: 3, value: [0.45, -5.22]}

# w_i(t): "a random disturbance with w_{i,1}, w_{i,2} in [-6, 6]" (Section 5); reproducible draws, held over
# each integration step (hold: null), so they depend on dt.
disturbance: {kind: uniform, bound: 6, seed: 1, hold: null}

# Fig. 2 shows t in [0, 2.5]. The closed loop is stiff: fixed-step RK4 needs a small dt; `stlgen design` recommends one (docs/numerics.md).
simulation: {t_end: 2.5, dt: 1.0e-4, save_every: 10, method: rk4}

design:
  smoothness: 2                     # eta of the smooth minimum (Section 2.1)
  # the k-hop PPSO's prescribed performance rho_r^i(t) = (rho0 - floor) exp(-decay t) + floor (Section 2.5);
  # it must shrink faster than the control funnels gamma(t)
  observer: {decay: 10, floor: 0.03}
  # control funnels gamma(t) (eq. (prescribed performance on the tasks)) are auto-tuned; to fix them, e.g.
  # tasks:
  #   2: {rho_max: 10, t_star: 1, margin: 0.5, conjuncts: [{gamma0: 200, gamma_inf: 5, decay: 5}, {}, {}]}

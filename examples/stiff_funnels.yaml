# A stiff closed loop: three single integrators x_i' = u_i (x_i in R^2), each with a task of two conjuncts.
# With smoothness eta = 2 the smooth conjunction costs ln(2)/2 = 0.35 of the robustness, and the smooth supremum
# rho_opt = 0.75 leaves little above it: rho_max = 0.377 and Gamma_psi(t) = smooth min_j gamma_j(t) narrows to
# about 0.012 by t = 1.5. The local stiffness ||d rho/dx||^2 (J^2 + eps J') / Gamma_psi^2 then reaches ~1e5 1/s:
# fixed-step RK4 leaves a funnel at dt = 1e-4 (t = 0.94) and 5e-5 (t = 1.09) and holds at 2.5e-5.
# `stlgen design` says so before any run (a-priori bound 2.3e-5) and recommends dt = 2e-5, seen to hold at
# 2e-5 and 1e-5; `stlgen simulate examples/stiff_funnels.yaml --out run --dt auto` runs there. The funnels are
# given explicitly (they are what the automatic tuning chose when this file was written).
name: stiff_funnels
models:
  single: {state: [p1, p2], input: 2, f: ["0", "0"], g: [["1", "0"], ["0", "1"]]}
agents:
  - {id: 1, model: single, initial_state: [0.0, 0.5], task: "F[0,1]( norm(x[1] - [0, 0]) <= 2 & norm(x[1] - [1.8, 0]) <= 2 )"}
  - {id: 2, model: single, initial_state: [1.0, 2.0], task: "F[0,1]( norm(x[2] - [0, 3]) <= 2 & norm(x[2] - [1.8, 3]) <= 2 )"}
  - {id: 3, model: single, initial_state: [3.0, 0.5], task: "F[0,1]( norm(x[3] - [3, 2]) <= 2 & norm(x[3] - [3, 3.8]) <= 2 )"}
communication: [[1, 2], [2, 3]]
disturbance: {kind: uniform, bound: 0.5, seed: 1, hold: null}
simulation: {t_end: 1.5, dt: 1.0e-4, save_every: 10}
design:
  smoothness: 2
  tasks:
    1: {rho_max: 0.3767, t_star: 1, margin: 0.0075, conjuncts: [{gamma0: 0.8991, gamma_inf: 0.3579, decay: 4.2557}, {gamma0: 0.8991, gamma_inf: 0.3579, decay: 4.2557}]}
    2: {rho_max: 0.3767, t_star: 1, margin: 0.0075, conjuncts: [{gamma0: 0.4969, gamma_inf: 0.3579, decay: 2.7605}, {gamma0: 0.4969, gamma_inf: 0.3579, decay: 2.7605}]}
    3: {rho_max: 0.3767, t_star: 1, margin: 0.0075, conjuncts: [{gamma0: 3.727, gamma_inf: 0.3579, decay: 6.2671}, {gamma0: 3.727, gamma_inf: 0.3579, decay: 6.2671}]}

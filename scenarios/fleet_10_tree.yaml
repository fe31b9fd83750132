# A generated fleet of 10 followers: Section V's leader, disturbance and
# quantizer, vessel_1 of Table 1 as the template, spread by a seed.
# python scripts/simulate.py --expand fleet_10_tree.yaml prints what runs.
# Units: eta (m, m, rad), v (m/s, m/s, rad/s), tau (N, N, N m), t in s.
name: fleet_10_tree
description: >-
  Ten followers on a binary tree (1 -> 2, 3; 2 -> 4, 5 ...), the leader reaching follower 1.
control_period: 0.01          # s, tau held over each period (ZOH)
duration: 100*pi              # s, one leader period (31,416 control steps)
integrator: {method: rk4, substeps: 1}
controller: {variant: paper}  # the printed law (20)-(26)

quantizer: {kind: hysteresis, chi0: 0.02, delta: 0.05}

leader:                       # p0(t), exact p0_dot
  kind: sinusoid
  components:
    - [{amplitude: 1.0, frequency: 0.02, phase: 0.25*pi, function: sin}]
    - [{amplitude: 1.0, frequency: 0.02, phase: pi/6, function: cos}]
    - [{amplitude: 0.5, frequency: 0.02, phase: 0.125*pi, function: sin}]

disturbance:                  # xi(t), Earth-frame acceleration, same for all
  kind: sinusoid
  components:
    - [{amplitude: 0.2, frequency: 0.05, phase: 0.125*pi, function: sin}]
    - [{amplitude: 0.1, frequency: 0.01, phase: 0, function: cos}]
    - [{amplitude: 0.01, frequency: 0.02, phase: 0, function: sin},
       {amplitude: 0.01, frequency: 0.01, phase: 0, function: cos}]

fleet:
  count: 10
  graph: {kind: tree, branching: 2}
  leader: {reaches: root, weight: 1}
  template:                     # vessel_1 of Section V
    M: [[14.97, 0, 0], [0, 14.95, 1.49], [0, 1.49, 4.8]]
    coriolis: [14.95, 1.49, 14.97]
    damping: {d11: [2, -0.5], d: [2, -0.5, -1]}
    theta: -1
    initial: {eta: [0.7, 0.9, 0.2], v: [0, 0, 0], thetahat: 0}
    gains: {C1: [8, 8, 8], C2: [4, 4, 6], d_K: 0.05, d_1: 0.05, varsigma: 1.0, gamma: 0.4}
  spread:                       # seeded: the same fleet on every run
    seed: 10
    M: {relative: 0.2}          # one factor per vessel
    theta: 1.0                  # theta in [-2, 0]
    initial.eta: [0.5, 0.5, 0.2]
    initial.v: [0.3, 0.3, 0.1]
    gains.C1: {relative: 0.2}

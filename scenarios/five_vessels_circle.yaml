# A template for your own fleet: five followers (the three Section V vessels
# and two more copies), a circular leader path, a tree-shaped graph
#   leader -> 1 -> 2 -> 3,   1 -> 4 -> 5
# and the hysteresis quantizer of Section V; they start near the leader's
# p0(0) = (1, 0, pi/2). Copy it and change what you need;
# every field is documented in the README ("Scenario files").
name: five_vessels_circle
description: >-
  Five followers on a tree graph tracking a circle of radius 1 m at 0.02 rad/s.
control_period: 0.01          # s
duration: 120                 # s
integrator: {method: rk4, substeps: 1}
# The printed law applies -M e2/(4 d_1) without J(q(psi))^T (INTERPRETATION
# section 4). Near psi = 0, as in Section V, that does not matter; on a circle
# psi sweeps through every heading and the printed law diverges (run it with
# variant: paper and see), so this scenario uses the frame-consistent law.
controller: {variant: frame_consistent}

graph:
  adjacency:                  # a_ik > 0: follower i receives from follower k
    - [0, 0, 0, 0, 0]
    - [1, 0, 0, 0, 0]
    - [0, 1, 0, 0, 0]
    - [1, 0, 0, 0, 0]
    - [0, 0, 0, 1, 0]
  leader_weights: [1, 0, 0, 0, 0]

quantizer: {kind: hysteresis, chi0: 0.02, delta: 0.05}

leader: {kind: circle, center: [0, 0], radius: 1.0, rate: 0.02, phase: 0}

disturbance:
  kind: sinusoid
  components:
  - - {amplitude: 0.2, frequency: 0.05, phase: 0.125*pi, function: sin}
  - - {amplitude: 0.1, frequency: 0.01, phase: 0, function: cos}
  - - {amplitude: 0.01, frequency: 0.02, phase: 0, function: sin}
    - {amplitude: 0.01, frequency: 0.01, phase: 0, function: cos}
followers:
- name: vessel_1
  M:
  - [14.97, 0, 0]
  - [0, 14.95, 1.49]
  - [0, 1.49, 4.8]
  coriolis: [14.95, 1.49, 14.97]
  damping:
    d11: [2, -0.5]
    d: [2, -0.5, -1]
  theta: -2
  initial:
    eta: [1.2, 0.1, 1.5]
    v: [0.1, 0.0, 0.0]
    thetahat: -1.9
  gains:
    C1: [10, 8, 9]
    C2: [3, 1, 7]
    d_K: 0.05
    d_1: 0.05
    varsigma: 1.5
    gamma: 0.3
- name: vessel_2
  M:
  - [9.99, 0, 0]
  - [0, 9.98, 3.95]
  - [0, 3.95, 4.8]
  coriolis: [9.98, 3.95, 9.99]
  damping:
    d11: [-0.5, -2]
    d: [0.5, -2, 1]
  theta: 0.5
  initial:
    eta: [0.9, -0.2, 1.6]
    v: [0.0, 0.1, 0.0]
    thetahat: 0.6
  gains:
    C1: [7, 7, 6]
    C2: [3, 2, 7]
    d_K: 0.05
    d_1: 0.05
    varsigma: 0.8
    gamma: 0.4
- name: vessel_3
  M:
  - [14.99, 0, 0]
  - [0, 15.05, 2.97]
  - [0, 2.97, 5.94]
  coriolis: [15.05, 2.97, 14.99]
  damping:
    d11: [1, -5]
    d: [1, -5, -1.5]
  theta: -1
  initial:
    eta: [1.1, 0.3, 1.4]
    v: [0.0, 0.0, 0.05]
    thetahat: -0.8
  gains:
    C1: [7, 9, 11]
    C2: [5, 6, 6]
    d_K: 0.05
    d_1: 0.05
    varsigma: 0.6
    gamma: 0.5
- name: vessel_4
  M:
  - [14.97, 0, 0]
  - [0, 14.95, 1.49]
  - [0, 1.49, 4.8]
  coriolis: [14.95, 1.49, 14.97]
  damping:
    d11: [2, -0.5]
    d: [2, -0.5, -1]
  theta: -2
  initial:
    eta: [0.8, 0.2, 1.7]
    v: [0.1, 0.0, 0.0]
    thetahat: 0.0
  gains:
    C1: [10, 8, 9]
    C2: [3, 1, 7]
    d_K: 0.05
    d_1: 0.05
    varsigma: 1.5
    gamma: 0.3
- name: vessel_5
  M:
  - [14.99, 0, 0]
  - [0, 15.05, 2.97]
  - [0, 2.97, 5.94]
  coriolis: [15.05, 2.97, 14.99]
  damping:
    d11: [1, -5]
    d: [1, -5, -1.5]
  theta: -1
  initial:
    eta: [1.3, -0.1, 1.5]
    v: [0.0, -0.1, 0.0]
    thetahat: 0.0
  gains:
    C1: [7, 9, 11]
    C2: [5, 6, 6]
    d_K: 0.05
    d_1: 0.05
    varsigma: 0.6
    gamma: 0.5

# Section V of the paper, exactly (INTERPRETATION.md sections 1-6).
# Units: eta (m, m, rad), v (m/s, m/s, rad/s), tau (N, N, N m), t in s.
name: paper_example
description: >-
  Three followers, leader -> 1 -> 2 and leader -> 3 (Fig. 3); hysteresis
  quantizer chi0 = 0.02, delta = 0.05 on all six components; one leader
  period, t in [0, 100 pi] s, T = 0.01 s.
control_period: 0.01          # s, tau held over each period (ZOH)
duration: 100*pi              # s, one leader period (31,416 control steps)
integrator: {method: rk4, substeps: 1}
controller: {variant: paper}  # the printed law (20)-(26)

graph:
  adjacency:                  # a_ik > 0: follower i receives from follower k
    - [0, 0, 0]
    - [1, 0, 0]
    - [0, 0, 0]
  leader_weights: [1, 0, 1]   # b_i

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

followers:
  - name: vessel_1
    M: [[14.97, 0, 0], [0, 14.95, 1.49], [0, 1.49, 4.8]]      # Table 1
    coriolis: [14.95, 1.49, 14.97]                              # l1, l2, l3
    damping: {d11: [2, -0.5], d: [2, -0.5, -1]}                 # Table 2
    theta: -2
    initial: {eta: [0.8, 1, 0.4], v: [0.5, 1.8, -0.1], thetahat: -1.9}
    gains: {C1: [10, 8, 9], C2: [3, 1, 7], d_K: 0.05, d_1: 0.05, varsigma: 1.5, gamma: 0.3}
  - name: vessel_2
    M: [[9.99, 0, 0], [0, 9.98, 3.95], [0, 3.95, 4.8]]
    coriolis: [9.98, 3.95, 9.99]
    damping: {d11: [-0.5, -2], d: [0.5, -2, 1]}
    theta: 0.5
    initial: {eta: [0.8, 1.5, 0], v: [-1, 0.2, -0.4], thetahat: 0.6}
    gains: {C1: [7, 7, 6], C2: [3, 2, 7], d_K: 0.05, d_1: 0.05, varsigma: 0.8, gamma: 0.4}
  - name: vessel_3
    M: [[14.99, 0, 0], [0, 15.05, 2.97], [0, 2.97, 5.94]]
    coriolis: [15.05, 2.97, 14.99]
    damping: {d11: [1, -5], d: [1, -5, -1.5]}
    theta: -1
    initial: {eta: [0.9, 1.3, 0.1], v: [0.2, -0.1, 0.7], thetahat: -0.8}
    gains: {C1: [7, 9, 11], C2: [5, 6, 6], d_K: 0.05, d_1: 0.05, varsigma: 0.6, gamma: 0.5}

# The paper's claims as requirements (fleet_core.requirements; docs/python_api.md#requirements):
# the tracking errors are ultimately bounded, and so is the estimate thetahat. The bounds: the
# paper's Figure 5 is not in the text we have; these hold on this simulator's run of Section V with
# the margins `python scripts/simulate.py scenarios/paper_example.yaml` prints (max |p_i - p0| after
# 20 s: 0.0538 m, |psi_i - psi0|: 0.025 rad; robustness 0.0062 and 0.0050).
requirements:
  tracking_bounded: "always[20:314](err < 0.06)"
  heading_bounded: "always[20:314](abs(err_psi) < 0.03)"
  thetahat_bounded: "always(thetahat < 2.5)"
  tau_bounded: "always[20:314](tau < 250)"

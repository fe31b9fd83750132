# Model error as a study: each follower's plant differs from the model its controller uses.
#   python scripts/study.py studies/model_error.yaml --doc docs/results.md
# Base: Section V (scenarios/paper_example.yaml), the full horizon (one leader period, 100 pi s), figures over
# t >= 50 s. The controllers keep the paper's M, C(v), Gamma(v); the plants get
#   mass:     M and the Coriolis coefficients (l1, l2, l3 are entries of M) scaled by the factor (mass and inertia)
#   damping:  the damping basis Gamma(v) (d11 and d) scaled by the factor (on top of the true theta)
#   thrusters: saturation |tau_j| <= limit and a first-order lag T_lag d(tau_applied)/dt = tau_cmd - tau_applied
base: ../scenarios/paper_example.yaml
window_start: 50

studies:
  model_mismatch:
    set: {"followers[*].plant_model": {}}
    grid:
      mass:
        set: ["followers[*].plant_model.M", "followers[*].plant_model.coriolis"]
        values: [{scale: 0.5}, {scale: 0.75}, {scale: 1}, {scale: 1.25}, {scale: 1.5}]
        labels: [-50%, -25%, 0%, +25%, +50%]
      damping:
        set: ["followers[*].plant_model.damping"]
        values: [{scale: 0.5}, {scale: 1}, {scale: 1.5}]
        labels: [-50%, 0%, +50%]
    table: [mass, damping, rms_error_mean, rms_error_max, max_error, peak_tau, diverged]

  thrusters:
    grid:
      thrusters:
        set: ["followers[*].thrusters"]
        values:
          - {lag: 0}
          - {lag: 0.05}
          - {lag: 0.1}
          - {lag: 0.15}
          - {lag: 0.2}
          - {saturation: [50, 50, 20]}
          - {saturation: [30, 30, 15]}
          - {saturation: [20, 20, 10]}
          - {saturation: [50, 50, 20], lag: 0.05}
          - {saturation: [50, 50, 20], lag: 0.1}
        labels: [none, lag 0.05 s, lag 0.1 s, lag 0.15 s, lag 0.2 s, "sat 50/50/20", "sat 30/30/15", "sat 20/20/10",
                 "sat 50/50/20 + lag 0.05 s", "sat 50/50/20 + lag 0.1 s"]
    table: [thrusters, rms_error_mean, rms_error_max, max_error, peak_tau, diverged, diverged_at_s]

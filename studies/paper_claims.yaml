# The paper's claims, checked by this project's own runs:
#   python scripts/study.py studies/paper_claims.yaml --doc docs/results.md
# Base: Section V (scenarios/paper_example.yaml). To keep the whole study to a
# few minutes the sweeps run 60 s of the 314 s horizon (figures over t >= 30 s);
# the theta-estimation row runs the full horizon (figures over t >= 50 s).
base: ../scenarios/paper_example.yaml
window_start: 30
claims_note: >-
  Measured by `python scripts/study.py studies/paper_claims.yaml --doc docs/results.md`
  (in-process, Section V's fleet; sweeps over t in [0, 60] s with figures over
  t >= 30 s, the theta row over the full horizon with figures over t >= 50 s;
  RMS = mean over the followers of RMS |p_i - p0|; changes/s = mean per
  follower and component). Tables and plots: `studies/out/paper_claims/`.

studies:
  delta:
    set: {duration: 60}
    grid:
      quantizer.delta: [0.01, 0.05, 0.1, 0.2, 0.3]
    plots: [{x: quantizer.delta, y: rms_error_mean}]

  gains:
    set: {duration: 60}
    grid:
      gain_scale: {scale: ["followers[*].gains.C1", "followers[*].gains.C2"], values: [0.5, 1, 2, 4]}
      quantizer:
        set: [quantizer]
        values: [{kind: hysteresis, chi0: 0.02, delta: 0.05}, {kind: identity}]
        labels: [hysteresis, none]
    plots: [{x: gain_scale, y: rms_error_mean, by: quantizer, log: true}]

  theta:
    window_start: 50
    grid:
      controller.variant: [paper]

  chattering:
    set: {duration: 60}
    grid:
      quantizer:                # the same levels u_j: u_min = chi0 = 0.02, delta = 0.05
        set: [quantizer]
        values: [{kind: logarithmic, u_min: 0.02, delta: 0.05}, {kind: hysteresis, chi0: 0.02, delta: 0.05}]
        labels: [logarithmic, hysteresis]
      control_period: [0.005, 0.01, 0.02]
    plots: [{x: control_period, y: q_vbar_changes_per_s, by: quantizer},
            {x: control_period, y: q_eta_changes_per_s, by: quantizer}]

  headings:                     # the whole problem turned by a heading h: every follower
    set:                        # starts at psi = h and the leader's psi gets the constant h
      duration: 60
      leader.components[2]:
        - {amplitude: 0.5, frequency: 0.02, phase: 0.125*pi, function: sin}
        - {amplitude: 0, frequency: 0, phase: 0, function: cos}      # + h cos(0 t) = h
    grid:
      controller.variant: [paper, frame_consistent]
      heading:
        set: ["followers[*].initial.eta[2]", "leader.components[2][1].amplitude"]
        values: [0, pi/6, pi/3, pi/2, 2*pi/3, 5*pi/6, pi]
    plots: [{x: heading, y: rms_error_mean, by: controller.variant, log: true}]

  heading_error:                # only the followers turned: an initial heading error
    set: {duration: 60}
    grid:
      controller.variant: [paper, frame_consistent]
      "followers[*].initial.eta[2]": [0, pi/6, pi/3, pi/2, 2*pi/3, 5*pi/6, pi]

claims:
  - claim: "The tracking error grows with the quantization parameter delta (the bound of Theorem 1 grows with it)"
    study: delta
    x: quantizer.delta
    y: rms_error_mean
    test: increasing
  - claim: "Larger gains C1, C2 shrink the tracking error (43), with quantization (hysteresis, Section V)"
    study: gains
    x: gain_scale
    y: rms_error_mean
    where: {quantizer: hysteresis}
    test: decreasing
  - claim: "Larger gains C1, C2 shrink the tracking error (43), without quantization"
    study: gains
    x: gain_scale
    y: rms_error_mean
    where: {quantizer: none}
    test: decreasing
  - claim: "thetahat estimates theta: final |thetahat - theta| small (at most 0.1)"
    study: theta
    y: thetahat_error_max
    test: at_most
    value: 0.1
  - claim: "The hysteresis quantizer changes q(vbar) less often than the logarithmic one (same levels), at every T"
    study: chattering
    y: q_vbar_changes_per_s
    among: quantizer
    winner: hysteresis
    by: control_period
    test: smallest
  - claim: "The hysteresis quantizer changes q(eta) less often than the logarithmic one (same levels), at every T"
    study: chattering
    y: q_eta_changes_per_s
    among: quantizer
    winner: hysteresis
    by: control_period
    test: smallest
  - claim: "The printed law (controller.variant paper) tracks at every heading h in [0, pi] (fleet and leader turned by h)"
    study: headings
    x: heading
    where: {controller.variant: paper}
    test: no_divergence
  - claim: "The frame-consistent law tracks at every heading h in [0, pi] (fleet and leader turned by h)"
    study: headings
    x: heading
    where: {controller.variant: frame_consistent}
    test: no_divergence
  - claim: "The printed law tracks from every initial heading error in [0, pi] (followers turned, leader not)"
    study: heading_error
    x: "followers[*].initial.eta[2]"
    where: {controller.variant: paper}
    test: no_divergence
  - claim: "The frame-consistent law tracks from every initial heading error in [0, pi] (followers turned, leader not)"
    study: heading_error
    x: "followers[*].initial.eta[2]"
    where: {controller.variant: frame_consistent}
    test: no_divergence

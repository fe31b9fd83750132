# Communication policies: tracking against messages, the trade-off a narrow link asks for (issue 14 part 3).
#   python scripts/study.py studies/communication.yaml --doc docs/communication.md
# In-process (fleet_core.communication, the simulator's held values), on Section V's fleet
# (scenarios/paper_example.yaml) and on ten vessels (scenarios/fleet_10_tree.yaml), 100 s of the horizon,
# figures over t >= 50 s. RMS = mean over the followers of RMS |p_i - p0|; messages/s = mean per follower
# of what it sent of q(eta), q(vbar), alpha and alpha_dot, heartbeats included.
# The presets, each with own_q held (the own controller holds what its rules send) and current (it reads its
# quantizer on board). Each sweep starts from the lean preset (own_q current) and varies
#   alpha threshold: the send-on-delta threshold of alpha and alpha_dot (absolute, every component)
#   min interval:    the minimum inter-event time of q(eta), q(vbar), alpha and alpha_dot
#   q(vbar) threshold: the send-on-delta threshold of q(vbar)
window_start: 50

studies:
  presets_paper_example:
    base: ../scenarios/paper_example.yaml
    set: {duration: 100, communication: {}}
    grid:
      communication.preset: [paper, lean]
      communication.own_q: [held, current]
    table: [communication.preset, communication.own_q, rms_error_mean, rms_error_max, messages_per_s,
            q_messages_per_s, alpha_messages_per_s, diverged]

  presets_fleet_10:
    base: ../scenarios/fleet_10_tree.yaml
    set: {duration: 100, communication: {}}
    grid:
      communication.preset: [paper, lean]
      communication.own_q: [held, current]
    table: [communication.preset, communication.own_q, rms_error_mean, rms_error_max, messages_per_s,
            q_messages_per_s, alpha_messages_per_s, diverged]

  sweep_paper_example:
    base: ../scenarios/paper_example.yaml
    set: {duration: 100, communication: {preset: lean, q_eta: {}, q_vbar: {}, alpha: {}, alpha_dot: {}}}
    grid: &sweep
      alpha_threshold:
        set: [communication.alpha.threshold, communication.alpha_dot.threshold]
        values: [0.05, 0.1, 0.2, 0.4]
      min_interval:
        set: [communication.q_eta.min_interval, communication.q_vbar.min_interval,
              communication.alpha.min_interval, communication.alpha_dot.min_interval]
        values: [0.05, 0.1, 0.2, 0.3]
      q_vbar_threshold:
        set: [communication.q_vbar.threshold]
        values: [0.05, 0.1, 0.2, 0.4]
    plots: [{x: messages_per_s, y: rms_error_mean, by: min_interval, front: true}]
    table: &front [alpha_threshold, min_interval, q_vbar_threshold, messages_per_s, q_messages_per_s,
                   alpha_messages_per_s, rms_error_mean, rms_error_max]
    table_rows: front

  sweep_fleet_10:
    base: ../scenarios/fleet_10_tree.yaml
    set: {duration: 100, communication: {preset: lean, q_eta: {}, q_vbar: {}, alpha: {}, alpha_dot: {}}}
    grid: *sweep
    plots: [{x: messages_per_s, y: rms_error_mean, by: min_interval, front: true}]
    table: *front
    table_rows: front

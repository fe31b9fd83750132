"""Plant node: integrates eq. (1) of one follower under the applied tau and publishes eta, vbar and v; the plant
adapter stands between an outside plant's odometry and the fleet."""

"""Quantizer node: publishes q(eta), q(vbar) of one follower; owns the hysteresis memory."""

"""Leader node: publishes p0 and p0_dot at each control step."""

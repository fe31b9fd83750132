"""Bringing up a run: the run and simulate commands, the pre-flight, the run directory, the processes and their
supervisor, emulated hosts and faults, the bag's verification, and the plan the launch file starts."""

"""Lockstep clock, recorder, node container and launch file of the fleet."""

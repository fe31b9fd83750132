"""Orchestration of fleet runs: run directories, processes, the lockstep, verification."""

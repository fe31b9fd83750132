"""The run's own nodes: the lockstep step master, the fleet clock, the recorder, the graph monitor, the live
view, the container that hosts several nodes in one process, and the bag player."""

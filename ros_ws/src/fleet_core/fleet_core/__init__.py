"""fleet_core: the mathematics of cooperative adaptive tracking control of
surface vessels from quantized states, with no ROS dependency.

One module per concept: the plant (1) (:mod:`fleet_core.vessel`), the graph and
(6) (:mod:`fleet_core.graph`), the tables of kinds (:mod:`fleet_core.kinds`), the
quantizers (44) (:mod:`fleet_core.quantizers`),
the control law (20)-(26) (:mod:`fleet_core.controller`), the scenario file
(:mod:`fleet_core.scenario`), the in-process simulator
(:mod:`fleet_core.simulator`) and the rest; ``help(fleet_core)`` lists them all,
the package README and docs/architecture.md give each one's job.
"""

from .errors import DivergenceError, FleetError, GraphError, ParameterError, QuantizerError, ScenarioError, ShapeError, TrajectoryError

__version__ = "0.1.0"

__all__ = [
    "DivergenceError", "FleetError", "GraphError", "ParameterError", "QuantizerError", "ScenarioError", "ShapeError", "TrajectoryError",
    "__version__",
]

"""fleet_core: the mathematics of cooperative adaptive tracking control of
surface vessels from quantized states, with no ROS dependency.

Modules, one concept each:

* :mod:`fleet_core.vessel`: the plant of eq. (1);
* :mod:`fleet_core.signals`: sums of sinusoids (xi(t), the paper's p0);
* :mod:`fleet_core.leader`: leader trajectories p0(t), p0_dot(t);
* :mod:`fleet_core.graph`: the communication graph of Section II and eq. (6);
* :mod:`fleet_core.kinds`: the tables of kinds (one registered entry each) and declared fields;
* :mod:`fleet_core.quantizers`: the quantizer kinds: uniform, logarithmic, hysteresis (44), identity;
* :mod:`fleet_core.communication`: communication policies (which messages go out, what receivers hold);
* :mod:`fleet_core.controller`: the controller (20)-(26) of one follower;
* :mod:`fleet_core.integrators`: one control period under zero-order hold;
* :mod:`fleet_core.scenario`: validated scenario files;
* :mod:`fleet_core.scenario_fields`: field paths of their problems, and their numbers;
* :mod:`fleet_core.scenario_sections`: their quantizer, leader, disturbance, model and gains sections;
* :mod:`fleet_core.simulator`: the in-process sampled-data simulator;
* :mod:`fleet_core.metrics`: figures of merit of a run.
"""

from .errors import DivergenceError, FleetError, GraphError, ParameterError, QuantizerError, ScenarioError, ShapeError, TrajectoryError

__version__ = "0.1.0"

__all__ = [
    "DivergenceError", "FleetError", "GraphError", "ParameterError", "QuantizerError", "ScenarioError", "ShapeError", "TrajectoryError",
    "__version__",
]

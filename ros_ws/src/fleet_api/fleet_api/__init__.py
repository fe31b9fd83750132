"""fleet_api: the Python API of the project, for a Python shell or a notebook.

Everything the commands do: a scenario in code, simulate it, run it on ROS 2, read a recording back, run a
study; every run gives a :class:`RunResult` of one shape, with the scenario's requirements evaluated on it.
Reference: docs/python_api.md.

>>> import fleet_api as fleet
>>> sc = fleet.with_fields(fleet.load_scenario("scenarios/paper_example.yaml"), {"duration": 5})
>>> res = fleet.simulate(sc)
>>> res["tau"].shape
(500, 3, 3)
"""

from fleet_core.errors import DivergenceError, FleetError, RequirementError, ScenarioError
from fleet_core.requirements import SIGNALS, FollowerVerdict, RequirementResult
from fleet_core.scenario import Scenario

from .api import (RunError, RunOutcome, as_scenario, load_run, load_scenario, run, scenario_from_dict, simulate, study,
                  with_fields)
from .results import MODES, SERIES, RunResult, Series

__version__ = "0.1.0"

__all__ = [
    "MODES", "SERIES", "SIGNALS", "DivergenceError", "FleetError", "FollowerVerdict", "RequirementError",
    "RequirementResult", "RunError", "RunOutcome", "RunResult", "Scenario", "ScenarioError", "Series",
    "__version__", "as_scenario", "load_run", "load_scenario", "run", "scenario_from_dict", "simulate", "study",
    "with_fields",
]

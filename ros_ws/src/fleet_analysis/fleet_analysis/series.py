"""A recorded run as time series, in the layout of the in-process simulator.

:func:`load_run` reads a bag (or a run directory holding ``bag/``) with
fleet_bag, without rclpy, and returns the same series names and shapes as
:class:`fleet_core.simulator.SimulationResult` over the steps the bag holds
completely, so a recorded run and an in-process run compare element by
element.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fleet_bag import Bag, BagError
from fleet_core.layouts import FOLLOWER_QUANTITIES, LEADER_QUANTITIES
from fleet_core.scenario import Scenario
from fleet_core.simulator import VECTOR_SERIES

from .lockstep_load import load_recorded
from .recording import CheckInputError, bag_path_of

#: series name -> (topic leaf, fields) for per-follower 3-vectors (from fleet_core.layouts)
VECTOR_TOPICS: dict[str, tuple[str, tuple[str, ...]]] = {
    name: (name, FOLLOWER_QUANTITIES[name].fields) for name in VECTOR_SERIES}
LEADER_TOPICS = {leaf: (f"/leader/{leaf}", q.fields) for leaf, q in LEADER_QUANTITIES.items()}

__all__ = ["LEADER_TOPICS", "VECTOR_TOPICS", "RunLoadError", "RunSeries", "bag_path_of", "load_run"]


class RunLoadError(BagError):
    """A bag cannot be read as a fleet run; the message names the file and the problem."""


@dataclass
class RunSeries:
    """Series of a recorded run over its ``steps`` complete steps."""

    bag_path: Path
    scenario: Scenario
    names: tuple[str, ...]
    steps: int
    t: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]]
    bag: Bag = field(repr=False)
    truncated: bool = False
    expected_steps: int | None = None

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.series[name]


def load_run(path: Path) -> RunSeries:
    """Read a fleet run's bag into series, up to its last complete step.

    The loading and validation are the checker's (:func:`fleet_analysis.lockstep_load.load_recorded`);
    this keeps only the simulator-shaped series.

    Raises:
        RunLoadError: the path is missing, not a readable bag, or not a fleet run.
    """
    try:
        rec = load_recorded(path)
    except CheckInputError as exc:
        raise RunLoadError(path, str(exc)) from exc
    return RunSeries(
        bag_path=rec.bag_path, scenario=rec.scenario, names=rec.names, steps=rec.steps, t=rec.t,
        series={k: v for k, v in rec.series.items() if k != "kappa"}, bag=rec.bag,
        truncated=rec.truncated, expected_steps=rec.expected_steps,
    )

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
import yaml
from numpy.typing import NDArray

from fleet_bag import Bag, BagContentError, BagError, open_bag
from fleet_core.errors import ScenarioError
from fleet_core.scenario import Scenario, parse_scenario

#: series name -> (topic leaf, fields) for per-follower 3-vectors
VECTOR_TOPICS: dict[str, tuple[str, tuple[str, str, str]]] = {
    "eta": ("eta", ("vector.x", "vector.y", "vector.z")),
    "v": ("v", ("twist.linear.x", "twist.linear.y", "twist.angular.z")),
    "vbar": ("vbar", ("twist.linear.x", "twist.linear.y", "twist.angular.z")),
    "q_eta": ("q_eta", ("vector.x", "vector.y", "vector.z")),
    "q_vbar": ("q_vbar", ("twist.linear.x", "twist.linear.y", "twist.angular.z")),
    "e1": ("e1", ("vector.x", "vector.y", "vector.z")),
    "alpha": ("alpha", ("twist.linear.x", "twist.linear.y", "twist.angular.z")),
    "alpha_dot": ("alpha_dot", ("accel.linear.x", "accel.linear.y", "accel.angular.z")),
    "e2": ("e2", ("vector.x", "vector.y", "vector.z")),
    "tau": ("tau", ("wrench.force.x", "wrench.force.y", "wrench.torque.z")),
}
LEADER_TOPICS = {
    "p0": ("/leader/p0", ("vector.x", "vector.y", "vector.z")),
    "p0_dot": ("/leader/p0_dot", ("twist.linear.x", "twist.linear.y", "twist.angular.z")),
}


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


def bag_path_of(path: Path) -> Path:
    """A run directory's bag, or the path itself."""
    p = Path(path)
    if (p / "bag").is_dir():
        return p / "bag"
    return p


def scenario_of(bag: Bag, path: Path) -> Scenario:
    raw = bag.attachments.get("scenario.yaml")
    if raw is None:
        raise RunLoadError(f"{path}: no scenario.yaml attachment: not a bag recorded by scripts/run.py")
    try:
        return parse_scenario(yaml.safe_load(raw.decode("utf-8")), source=f"{path} (recorded scenario)")
    except (yaml.YAMLError, UnicodeDecodeError, ScenarioError) as exc:
        raise RunLoadError(f"{path}: recorded scenario is unreadable: {exc}") from exc


def _vec(bag: Bag, topic: str, fields: tuple[str, str, str], path: Path) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    if topic not in bag.topics:
        raise BagContentError(f"{path}: topic {topic} is missing")
    arr = bag.read_arrays(topic, ["stamp_ns", *fields])
    return arr["stamp_ns"], np.stack([arr[f] for f in fields], axis=1).astype(np.float64)


def load_run(path: Path) -> RunSeries:
    """Read a fleet run's bag into series; truncated bags up to their last complete step."""
    bag_path = bag_path_of(Path(path))
    bag = open_bag(bag_path)
    scenario = scenario_of(bag, bag_path)
    names = tuple(f.name for f in scenario.followers)
    period_ns = scenario.period_ns
    raw: dict[str, list[NDArray[np.float64]]] = {name: [] for name in VECTOR_TOPICS}
    raw["thetahat"] = []
    raw["thetahat_dot"] = []
    lengths = []
    for ns in names:
        for name, (leaf, fields) in VECTOR_TOPICS.items():
            stamps, values = _vec(bag, f"/{ns}/{leaf}", fields, bag_path)
            raw[name].append(_by_step(stamps, values, period_ns, f"/{ns}/{leaf}", bag_path))
            lengths.append(len(raw[name][-1]))
        stamps, th = _vec(bag, f"/{ns}/thetahat", ("vector.x", "vector.y", "vector.z"), bag_path)
        th = _by_step(stamps, th, period_ns, f"/{ns}/thetahat", bag_path)
        raw["thetahat"].append(th[:, 0])
        raw["thetahat_dot"].append(th[:, 1])
        lengths.append(len(th))
    leader: dict[str, NDArray[np.float64]] = {}
    for name, (topic, fields) in LEADER_TOPICS.items():
        stamps, values = _vec(bag, topic, fields, bag_path)
        leader[name] = _by_step(stamps, values, period_ns, topic, bag_path)
        lengths.append(len(leader[name]))
    K = min(lengths)
    series: dict[str, NDArray[np.float64]] = {}
    for name, parts in raw.items():
        series[name] = np.stack([p[:K] for p in parts], axis=1)
    for name, values in leader.items():
        series[name] = values[:K]
    expected = bag.metadata.get("steps")
    return RunSeries(
        bag_path=bag_path, scenario=scenario, names=names, steps=K,
        t=np.arange(K, dtype=np.float64) * scenario.control_period, series=series, bag=bag,
        truncated=bag.truncated, expected_steps=int(expected) if expected and expected.isdigit() else None,
    )


def _by_step(stamps: NDArray[np.int64], values: NDArray[np.float64], period_ns: int, topic: str,
             path: Path) -> NDArray[np.float64]:
    """Values of steps 0, 1, ... in order, up to the first gap (a gap ends the usable run)."""
    steps = stamps // period_ns
    n = len(steps)
    ok = np.flatnonzero(steps != np.arange(n))
    end = int(ok[0]) if len(ok) else n
    if end == 0 and n:
        raise BagContentError(f"{path}: {topic} does not start at step 0 (first stamp {int(stamps[0])} ns)")
    return values[:end]

"""What an in-process run records: the series and their shapes, the block recorder, the result (``.npz``).

Both simulators (fleet_core.simulator, follower by follower; fleet_core.simulate_lanes,
every follower a lane) write their rows through one :class:`Recorder` and
return one :class:`SimulationResult`.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .communication import LEADER_KINDS, TOPIC_KINDS
from .scenario import Scenario, parse_scenario

#: Per-step, per-follower 3-vector series, in the order they are saved.
VECTOR_SERIES = ("eta", "v", "vbar", "q_eta", "q_vbar", "e1", "alpha", "alpha_dot", "e2", "tau")
#: Per-step, per-follower scalar series.
SCALAR_SERIES = ("thetahat", "thetahat_dot")
#: Per-step leader series.
LEADER_SERIES = ("p0", "p0_dot")
#: What ``simulate(record=...)`` keeps: every series, or only those the figures
#: of merit (fleet_core.metrics.run_metrics) read, a third of the memory (a
#: hundred followers over the paper horizon: about 300 MB instead of 800 MB).
RECORD_MODES = ("all", "metrics")
METRICS_SERIES = ("eta", "q_eta", "q_vbar", "tau", "thetahat", "p0", "p0_dot")


def sample_time(k: int, period: float) -> float:
    """t_k = k T: the one expression every part of the system uses for t_k."""
    return k * period


@dataclass
class SimulationResult:
    """Time series of a run, sampled at t_k, k = 0..K-1.

    ``series[name]`` has shape (K, N, 3) for :data:`VECTOR_SERIES`, (K, N)
    for :data:`SCALAR_SERIES` and (K, 3) for :data:`LEADER_SERIES`; ``t`` has
    shape (K,). ``tau`` at row k is the input held over [t_k, t_(k+1)] and
    ``thetahat`` the estimate used at t_k.
    """

    scenario: Scenario
    t: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]]
    final_state: NDArray[np.float64]
    quantizer_memory: list[list[int]]
    #: messages each follower sent of each kind (fleet_core.communication.TOPIC_KINDS) under the run's
    #: communication policy, heartbeats included: {kind: (N,) int64}
    messages: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    #: messages the leader sent of p0 and p0_dot (fleet_core.communication.LEADER_KINDS): {kind: count}
    leader_messages: dict[str, int] = field(default_factory=dict)

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.series[name]

    def save(self, path: str | Path) -> Path:
        """Write an ``.npz`` holding every series and the scenario YAML.

        Returns the path written: NumPy appends ``.npz`` to a name without it.
        """
        p = Path(path)
        if not p.name.endswith(".npz"):
            p = p.with_name(p.name + ".npz")
        arrays: dict[str, Any] = dict(
            t=self.t, final_state=self.final_state,
            quantizer_memory=np.array(self.quantizer_memory, dtype=np.int64),
            scenario_yaml=np.array(self.scenario.to_yaml()), **self.series,
            **{f"messages_{kind}": counts for kind, counts in self.messages.items()},
            **{f"messages_{kind}": np.int64(count) for kind, count in self.leader_messages.items()},
        )
        np.savez_compressed(p, **arrays)
        return p

    @staticmethod
    def load(path: str | Path) -> "SimulationResult":
        import yaml

        with np.load(Path(path)) as data:
            scenario = parse_scenario(yaml.safe_load(str(data["scenario_yaml"])), source=str(path))
            names = VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES
            return SimulationResult(
                scenario=scenario, t=data["t"], series={n: data[n] for n in names if n in data},
                final_state=data["final_state"],
                quantizer_memory=data["quantizer_memory"].tolist(),
                messages={kind: data[f"messages_{kind}"] for kind in TOPIC_KINDS if f"messages_{kind}" in data},
                leader_messages={kind: int(data[f"messages_{kind}"]) for kind in LEADER_KINDS
                                 if f"messages_{kind}" in data},
            )


#: Rows of each series gathered in a flat buffer before they are copied into the
#: run's arrays (or handed to ``on_block``).
BLOCK_ROWS = 1024
def _shape(name: str, rows: int, n: int) -> tuple[int, ...]:
    if name in VECTOR_SERIES:
        return (rows, n, 3)
    if name in SCALAR_SERIES:
        return (rows, n)
    return (rows, 3)


OnBlock = Callable[[int, dict[str, NDArray[np.float64]]], None]


class Recorder:
    """The series of one scenario's run, block by block: into preallocated arrays and/or handed on."""

    def __init__(self, names: Sequence[str], K: int, n: int, period: float, keep: bool,
                 on_block: OnBlock | None) -> None:
        # array.array: one C double per value, appended from tuples without
        # building Python objects (keeping millions of small tuples alive cost
        # about as much as the simulation itself)
        self.buffers = {name: array("d") for name in names}
        self.n = n
        self.period = period
        self.series = {name: np.empty(_shape(name, K, n)) for name in names} if keep else {}
        self.on_block = on_block
        self.k0 = 0

    def flush(self, k_end: int) -> None:
        """Rows k0 .. k_end - 1 are in the buffers: :meth:`store` them, empty the buffers."""
        rows = k_end - self.k0
        self.store(k_end, {name: np.frombuffer(buf, dtype=np.float64).reshape(_shape(name, rows, self.n))
                           for name, buf in self.buffers.items()})
        for buf in self.buffers.values():
            del buf[:]

    def store(self, k_end: int, rows: dict[str, NDArray[np.float64]]) -> None:
        """Rows k0 .. k_end - 1 of every series (views the caller reuses: copied here)."""
        # t_k of the rows, as SimulationResult.t has them
        block: dict[str, NDArray[np.float64]] = {"t": np.arange(self.k0, k_end, dtype=np.float64) * self.period}
        for name, view in rows.items():
            if name in self.series:
                self.series[name][self.k0:k_end] = view
                block[name] = self.series[name][self.k0:k_end]
            else:
                block[name] = view.copy()
        rows.clear()  # drop the views (a buffer that exports one cannot be emptied)
        if self.on_block is not None:
            self.on_block(self.k0, block)
        self.k0 = k_end



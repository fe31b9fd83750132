"""In-process simulator of a whole scenario (INTERPRETATION section 6).

At ``t_k = k T``: sample eta(t_k) and vbar(t_k); quantize (the hysteresis
memory advances one sample); every controller computes e1, alpha, tau from
quantized values only; ``thetahat_(k+1) = thetahat_k + T thetahat_dot_k``
(explicit Euler); each plant integrates [t_k, t_(k+1)] with tau_k held.

It is built from the very kernels the ROS nodes call, in the same order of
floating-point operations, so a distributed lockstep run of a scenario
reproduces this one bit for bit.
"""

from __future__ import annotations

import gc
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validate import Vec3
from .controller import ZERO3, FollowerLaw
from .errors import DivergenceError, QuantizerError
from .integrators import integrate_period
from .quantizers import StateQuantizer
from .scenario import Scenario, parse_scenario
from .vessel import State6, earth_velocity_kernel, require_finite_state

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


def neighbour_alpha(
    laws: list[FollowerLaw], neighbours: list[list[int]], order: list[int] | None, sweeps: int,
    e1: list[Vec3], e1_dot: list[Vec3],
) -> list[tuple[Vec3, Vec3]]:
    """alpha_i and alpha_dot_i of every follower at one instant, eqs. (24), (26).

    Acyclic graph (``order`` given): one pass in topological order. With
    cycles: ``sweeps`` Jacobi sweeps of the neighbour iteration from zero,
    each sweep using only the in-neighbours' previous values, exactly what
    the distributed controllers do over topics.
    """
    n = len(laws)
    if order is not None:
        out: list[tuple[Vec3, Vec3]] = [(ZERO3, ZERO3)] * n
        for i in order:
            out[i] = laws[i].virtual_control(e1[i], e1_dot[i], [out[k] for k in neighbours[i]])
        return out
    cur: list[tuple[Vec3, Vec3]] = [(ZERO3, ZERO3)] * n
    for _ in range(sweeps):
        cur = [laws[i].virtual_control(e1[i], e1_dot[i], [cur[k] for k in neighbours[i]]) for i in range(n)]
    return cur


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
            )


def simulate(
    scenario: Scenario, *, steps: int | None = None,
    progress: Callable[[int, int], None] | None = None, record: str = "all",
) -> SimulationResult:
    """Run ``scenario`` in-process for ``steps`` control steps (default: its duration).

    ``record="metrics"`` keeps only :data:`METRICS_SERIES`; the run itself is
    the same either way.
    """
    if record not in RECORD_MODES:
        raise ValueError(f"record: unknown {record!r}, expected one of {RECORD_MODES}")
    # The kernels allocate millions of short-lived tuples, none of them
    # cyclic: the cyclic garbage collector would only spend time on them.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        return _simulate(scenario, steps, progress, record == "all")
    finally:
        if was_enabled:
            gc.enable()


def _simulate(
    scenario: Scenario, steps: int | None, progress: Callable[[int, int], None] | None,
    record_all: bool,
) -> SimulationResult:
    K = scenario.steps if steps is None else int(steps)
    T = scenario.control_period
    n = scenario.N
    graph = scenario.graph
    laws = [scenario.law(i) for i in range(n)]
    plants = [f.plant for f in scenario.followers]
    # model error: thrusters between tau and the hull (None: tau as commanded), their applied tau from rest
    thrusters = [f.thrusters for f in scenario.followers]
    applied: list[Vec3] = [ZERO3] * n
    quants = [StateQuantizer(f.quantizer) for f in scenario.followers]
    neighbours = [[k for k, _ in graph.in_neighbours(i)] for i in range(n)]
    order = graph.topological_order()
    sweeps = graph.jacobi_sweeps()
    spec = scenario.integrator
    leader = scenario.leader

    states: list[State6] = [tuple(f.eta0) + tuple(f.v0) for f in scenario.followers]  # type: ignore[misc]
    thetahat = [f.thetahat0 for f in scenario.followers]
    # Every series is recorded as flat float64 in an array.array (one C
    # double per value): keeping millions of small tuples alive instead cost
    # about as much as the simulation itself (allocation, then freeing them).
    # (with record_all False the detail series stay empty and are left out)
    rec = {name: array("d") for name in VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES}
    put_eta, put_v, put_vbar = rec["eta"].extend, rec["v"].extend, rec["vbar"].extend
    put_qe, put_qv, put_e1 = rec["q_eta"].extend, rec["q_vbar"].extend, rec["e1"].extend
    put_al, put_ald = rec["alpha"].extend, rec["alpha_dot"].extend
    put_e2, put_tau = rec["e2"].extend, rec["tau"].extend
    put_th, put_thd = rec["thetahat"].extend, rec["thetahat_dot"].extend
    put_p0, put_p0d = rec["p0"].extend, rec["p0_dot"].extend
    followers = range(n)
    names = [f.name for f in scenario.followers]
    every = max(1, K // 100)

    for k in range(K):
        t = sample_time(k, T)
        p0 = leader.p0(t)
        p0_dot = leader.p0_dot(t)
        q = []
        for i in followers:
            s = states[i]
            eta = (s[0], s[1], s[2])
            v = (s[3], s[4], s[5])
            vbar = earth_velocity_kernel(s[2], v)
            try:
                qi = quants[i](eta, vbar)
            except QuantizerError as exc:
                raise DivergenceError(f"{names[i]}: quantizer at step {k} (t = {t:g} s): {exc}") from exc
            q.append(qi)
            put_eta(eta)
            if record_all:
                put_v(v)
                put_vbar(vbar)
            put_qe(qi[0])
            put_qv(qi[1])
        errs = [
            laws[i].tracking_errors(q[i][0], q[i][1], [q[j] for j in neighbours[i]], p0, p0_dot)
            for i in followers
        ]
        e1 = [e[0] for e in errs]
        alphas = neighbour_alpha(laws, neighbours, order, sweeps, e1, [e[1] for e in errs])
        put_th(thetahat)
        put_p0(p0)
        put_p0d(p0_dot)
        # Each follower's control uses values of t_k only, so controlling and
        # integrating follower by follower computes what "all controls, then
        # all plants" would, bit for bit.
        for i in followers:
            qi = q[i]
            al = alphas[i]
            out = laws[i].control(qi[0], qi[1], e1[i], al[0], al[1], thetahat[i])
            put_tau(out.tau)
            if record_all:
                put_e1(e1[i])
                put_al(al[0])
                put_ald(al[1])
                put_e2(out.e2)
                put_thd((out.thetahat_dot,))
            thetahat[i] = thetahat[i] + T * out.thetahat_dot
            th = thrusters[i]
            if th is None:
                states[i] = integrate_period(plants[i], states[i], out.tau, t, T, spec)
            else:
                states[i], applied[i] = th.integrate(plants[i], states[i], applied[i], out.tau, t, T, spec)
            require_finite_state(states[i], names[i], k, t)
        if progress is not None and (k % every == 0 or k == K - 1):
            progress(k + 1, K)

    series: dict[str, NDArray[np.float64]] = {}
    for name, values in rec.items():
        if not record_all and name not in METRICS_SERIES:
            continue
        flat = np.frombuffer(values, dtype=np.float64) if len(values) else np.zeros(0)
        if name in VECTOR_SERIES:
            series[name] = flat.reshape(K, n, 3)
        elif name in SCALAR_SERIES:
            series[name] = flat.reshape(K, n)
        else:
            series[name] = flat.reshape(K, 3)
    return SimulationResult(
        scenario=scenario, t=np.arange(K, dtype=np.float64) * T, series=series,
        final_state=np.asarray(states, dtype=np.float64),
        quantizer_memory=[qz.memory() for qz in quants],
    )

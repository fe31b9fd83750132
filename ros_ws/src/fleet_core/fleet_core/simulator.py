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
import math
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validate import Vec3
from .controller import ZERO3, FollowerLaw
from .errors import DivergenceError, QuantizerError
from .integrators import IntegratorSpec, Plant, integrate_period
from .quantizers import StateQuantizer
from .scenario import Scenario, parse_scenario
from .signals import SinusoidSignal
from .vessel import State6, VesselModel, earth_velocity_kernel, require_finite_state, rhs_kernel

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


#: Rows of each series gathered in a flat buffer before they are copied into the
#: run's arrays (or handed to ``on_block``).
BLOCK_ROWS = 1024
#: From this many followers on (and with RK4) the plants are integrated as
#: lanes of NumPy arrays, one lane per follower (:class:`FleetPlant`): the same
#: bits, and fewer Python operations per follower than calling the kernels one
#: follower at a time. Below it, the arrays' per-call overhead costs more than
#: it saves (measured: ``benchmarks/bench_core.py --lanes``).
LANES_MIN_FOLLOWERS = 8


def _lanes_cos(x: Any) -> Any:
    # math.cos per lane: NumPy's own cos may differ from libm's by an ulp on some CPUs
    return np.fromiter(map(math.cos, x.tolist()), np.float64, len(x))


def _lanes_sin(x: Any) -> Any:
    return np.fromiter(map(math.sin, x.tolist()), np.float64, len(x))


class FleetPlant:
    """The plants of a fleet as one set of lanes: NumPy arrays holding one value per follower.

    :func:`fleet_core.vessel.rhs_kernel` and the RK4 of
    :func:`fleet_core.integrators.integrate_period` are plain arithmetic on
    their arguments; fed arrays they perform, lane by lane, the IEEE operations
    they perform on one follower's floats, in the same order (NumPy's
    elementwise +, -, * and / round exactly as Python's do, and sin/cos are
    math's, per lane). So :meth:`step` gives every follower the state
    ``integrate_period(plant_i, ...)`` would, bit for bit
    (tests/test_core_simulator.py checks it), with one Python operation per
    fleet instead of one per follower.
    """

    def __init__(self, plants: Sequence[Plant]) -> None:
        def lanes(values: Sequence[float]) -> Any:
            return np.array(values, dtype=np.float64)

        models = [p.model for p in plants]
        minvs = [p._minv for p in plants]  # type: ignore[attr-defined]  # what each plant integrates with
        def rows(mats: Sequence[tuple[Vec3, Vec3, Vec3]]) -> Any:
            return tuple(tuple(lanes([m[r][c] for m in mats]) for c in range(3)) for r in range(3))

        model: Any = VesselModel(
            M=rows([m.M for m in models]),
            coriolis=tuple(lanes([m.coriolis[j] for m in models]) for j in range(3)),
            d11=tuple(lanes([m.d11[j] for m in models]) for j in range(2)),
            d=tuple(lanes([m.d[j] for m in models]) for j in range(3)),
        )
        minv: Any = rows(minvs)
        theta: Any = lanes([p.theta for p in plants])
        self._rhs = rhs_kernel(model, minv, theta, cos=_lanes_cos, sin=_lanes_sin)
        first = plants[0].disturbance
        # one xi(t) for the whole fleet (the usual case) broadcasts as floats
        self.disturbance: Any = first if all(p.disturbance == first for p in plants) \
            else _LaneSignal([p.disturbance for p in plants])

    def step(self, states: Sequence[State6], taus: Sequence[Vec3], t: float, period: float,
             spec: IntegratorSpec, names: Sequence[str], k: int) -> list[State6]:
        """Every follower's state at ``t + period`` (RK4), checked finite as the one-follower path checks it."""
        x: Any = tuple(np.array(c, dtype=np.float64) for c in zip(*states))
        u: Any = tuple(np.array(c, dtype=np.float64) for c in zip(*taus))
        out: Any = integrate_period(self, x, u, t, period, spec)  # type: ignore[arg-type]
        s0, s1, s2, s3, s4, s5 = out
        total: Any = s0 + s1 + s2 + s3 + s4 + s5  # require_finite_state's sum, per lane
        nxt: list[State6] = list(zip(*(c.tolist() for c in out)))
        if not np.isfinite(total).all():
            for i, state in enumerate(nxt):
                require_finite_state(state, names[i], k, t)
        return nxt


class _LaneSignal:
    """xi(t) of followers with different disturbances: the lanes of their values."""

    def __init__(self, signals: Sequence[SinusoidSignal]) -> None:
        self.signals = list(signals)

    def value(self, t: float) -> tuple[Any, Any, Any]:
        values = [sig.value(t) for sig in self.signals]
        return (np.array([v[0] for v in values]), np.array([v[1] for v in values]),
                np.array([v[2] for v in values]))


def simulate(
    scenario: Scenario, *, steps: int | None = None,
    progress: Callable[[int, int], None] | None = None, record: str = "all",
    keep: bool = True, on_block: Callable[[int, dict[str, NDArray[np.float64]]], None] | None = None,
    lanes: bool | None = None,
) -> SimulationResult:
    """Run ``scenario`` in-process for ``steps`` control steps (default: its duration).

    ``record="metrics"`` keeps only :data:`METRICS_SERIES`; the run itself is
    the same either way. ``on_block(k0, series)`` receives the recorded series
    of rows k0, k0 + 1, ... (and their times, ``series["t"]``) block by block as the run goes (for example a
    :class:`fleet_core.metrics.MetricsAccumulator`); with ``keep=False`` the
    result holds no series at all, so a long run of a large fleet needs no
    memory for them. ``lanes`` forces the plants to be integrated as lanes
    (:class:`FleetPlant`) or one by one; the default picks lanes from
    :data:`LANES_MIN_FOLLOWERS` followers on. Both give the same bits.
    """
    if record not in RECORD_MODES:
        raise ValueError(f"record: unknown {record!r}, expected one of {RECORD_MODES}")
    # The kernels allocate millions of short-lived tuples, none of them
    # cyclic: the cyclic garbage collector would only spend time on them.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        return _simulate(scenario, steps, progress, record == "all", keep, on_block, lanes)
    finally:
        if was_enabled:
            gc.enable()


def _shape(name: str, rows: int, n: int) -> tuple[int, ...]:
    if name in VECTOR_SERIES:
        return (rows, n, 3)
    if name in SCALAR_SERIES:
        return (rows, n)
    return (rows, 3)


class _Recorder:
    """The series of a run: flat buffers of one block, copied into preallocated arrays and/or handed on."""

    def __init__(self, names: Sequence[str], K: int, n: int, period: float, keep: bool,
                 on_block: Callable[[int, dict[str, NDArray[np.float64]]], None] | None) -> None:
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
        """Rows k0 .. k_end - 1 are in the buffers: store or hand them on, empty the buffers."""
        rows = k_end - self.k0
        # t_k of the rows, as SimulationResult.t has them
        block: dict[str, NDArray[np.float64]] = {"t": np.arange(self.k0, k_end, dtype=np.float64) * self.period}
        for name, buf in self.buffers.items():
            view = np.frombuffer(buf, dtype=np.float64).reshape(_shape(name, rows, self.n))
            if name in self.series:
                self.series[name][self.k0:k_end] = view
                block[name] = self.series[name][self.k0:k_end]
            else:
                block[name] = view.copy()
            del view  # releases the buffer so it can be emptied
            del buf[:]
        if self.on_block is not None:
            self.on_block(self.k0, block)
        self.k0 = k_end


def _simulate(
    scenario: Scenario, steps: int | None, progress: Callable[[int, int], None] | None,
    record_all: bool, keep: bool, on_block: Callable[[int, dict[str, NDArray[np.float64]]], None] | None,
    lanes: bool | None,
) -> SimulationResult:
    K = scenario.steps if steps is None else int(steps)
    T = scenario.control_period
    n = scenario.N
    graph = scenario.graph
    laws = [scenario.law(i) for i in range(n)]
    plants = [f.plant for f in scenario.followers]
    quants = [StateQuantizer(f.quantizer) for f in scenario.followers]
    neighbours = [[k for k, _ in graph.in_neighbours(i)] for i in range(n)]
    order = graph.topological_order()
    sweeps = graph.jacobi_sweeps()
    spec = scenario.integrator
    leader = scenario.leader
    if lanes is None:
        lanes = n >= LANES_MIN_FOLLOWERS
    fleet_plant = FleetPlant(plants) if lanes and spec.method == "rk4" else None

    states: list[State6] = [tuple(f.eta0) + tuple(f.v0) for f in scenario.followers]  # type: ignore[misc]
    thetahat = [f.thetahat0 for f in scenario.followers]
    names = [f.name for f in scenario.followers]
    recorded = VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES if record_all else METRICS_SERIES
    rec = _Recorder(recorded, K, n, T, keep, on_block)
    # (the detail series are only appended to with record_all)
    buf = {name: rec.buffers.get(name, array("d")) for name in VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES}
    put_eta, put_v, put_vbar = buf["eta"].extend, buf["v"].extend, buf["vbar"].extend
    put_qe, put_qv, put_e1 = buf["q_eta"].extend, buf["q_vbar"].extend, buf["e1"].extend
    put_al, put_ald = buf["alpha"].extend, buf["alpha_dot"].extend
    put_e2, put_tau = buf["e2"].extend, buf["tau"].extend
    put_th, put_thd = buf["thetahat"].extend, buf["thetahat_dot"].extend
    put_p0, put_p0d = buf["p0"].extend, buf["p0_dot"].extend
    followers = range(n)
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
        taus = []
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
            if fleet_plant is None:
                states[i] = integrate_period(plants[i], states[i], out.tau, t, T, spec)
                require_finite_state(states[i], names[i], k, t)
            else:
                taus.append(out.tau)
        if fleet_plant is not None:
            states = fleet_plant.step(states, taus, t, T, spec, names, k)
        if k + 1 - rec.k0 == BLOCK_ROWS or k == K - 1:
            rec.flush(k + 1)
        if progress is not None and (k % every == 0 or k == K - 1):
            progress(k + 1, K)

    return SimulationResult(
        scenario=scenario, t=np.arange(K, dtype=np.float64) * T, series=rec.series,
        final_state=np.asarray(states, dtype=np.float64),
        quantizer_memory=[qz.memory() for qz in quants],
    )

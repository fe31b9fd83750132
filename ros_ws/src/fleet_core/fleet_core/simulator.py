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
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validate import Vec3
from .communication import LEADER_KINDS, TOPIC_KINDS, EventGate
from .controller import ZERO3, FollowerLaw
from .errors import DivergenceError, QuantizerError
from .integrators import integrate_period
from .lanes import (FleetLaw, FleetPlant, FleetQuantizer, LaneMessages, earth_velocity_lanes,
                    require_finite_lanes)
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
    send: Callable[[int, tuple[Vec3, Vec3]], tuple[Vec3, Vec3]] | None = None,
) -> list[tuple[Vec3, Vec3]]:
    """alpha_i and alpha_dot_i of every follower at one instant, eqs. (24), (26).

    Acyclic graph (``order`` given): one pass in topological order. With
    cycles: ``sweeps`` Jacobi sweeps of the neighbour iteration from zero,
    each sweep using only the in-neighbours' previous values, exactly what
    the distributed controllers do over topics. ``send(i, (alpha_i,
    alpha_dot_i))`` (acyclic graphs only) returns what follower i's
    out-neighbours hold of it under the run's communication policy
    (fleet_core.communication): they compute theirs from that; without it
    they hold the values themselves.
    """
    n = len(laws)
    if order is not None:
        out: list[tuple[Vec3, Vec3]] = [(ZERO3, ZERO3)] * n
        held = out if send is None else [(ZERO3, ZERO3)] * n
        for i in order:
            out[i] = laws[i].virtual_control(e1[i], e1_dot[i], [held[k] for k in neighbours[i]])
            if send is not None:
                held[i] = send(i, out[i])
        return out
    if send is not None:
        raise ValueError("send: a policy for alpha needs an acyclic graph (order)")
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
#: From this many followers on (and with RK4) a run steps all followers at once
#: as lanes of NumPy arrays (fleet_core.lanes): the same bits, and fewer Python
#: operations per follower than calling the kernels one follower at a time.
#: Below it, the arrays' per-call overhead (about 0.3 ms a step) costs more
#: than it saves: ``benchmarks/bench_core.py --lanes on`` / ``--lanes off`` on
#: scenarios/fleet_100_tree.yaml with 24 followers, 466 / 415 us a step; with
#: 32, 539 / 580.
LANES_MIN_FOLLOWERS = 28


def simulate(
    scenario: Scenario, *, steps: int | None = None,
    progress: Callable[[int, int], None] | None = None, record: str = "all",
    keep: bool = True, on_block: Callable[[int, dict[str, NDArray[np.float64]]], None] | None = None,
    lanes: bool | None = None,
) -> SimulationResult:
    """Run ``scenario`` in-process for ``steps`` control steps (default: its duration).

    ``record="metrics"`` keeps only :data:`METRICS_SERIES`; the run itself is
    the same either way. ``on_block(k0, series)`` receives the recorded series
    of rows k0, k0 + 1, ... (and their times, ``series["t"]``) block by block
    as the run goes (for example into a
    :class:`fleet_core.metrics.MetricsAccumulator`); with ``keep=False`` the
    result holds no series at all, so a long run of a large fleet needs no
    memory for them. ``lanes`` steps all followers at once as NumPy lanes
    (fleet_core.lanes) or one by one; the default picks lanes from
    :data:`LANES_MIN_FOLLOWERS` followers on (RK4, no thrusters). Both give the same bits.
    """
    if record not in RECORD_MODES:
        raise ValueError(f"record: unknown {record!r}, expected one of {RECORD_MODES}")
    K = scenario.steps if steps is None else int(steps)
    if lanes is None:
        lanes = scenario.N >= LANES_MIN_FOLLOWERS
    with _no_cyclic_gc(), _lanes_errstate():
        if lanes and _lanes_can_run(scenario):
            return _simulate_lanes([scenario], K, progress, record == "all", keep, [on_block])[0]
        return _simulate(scenario, K, progress, record == "all", keep, on_block)


def _lanes_can_run(scenario: Scenario) -> bool:
    """RK4, no follower with thrusters (their saturation and lag are stepped one follower at a time), and a
    communication policy whose receivers hold the current values (a held value is stepped one at a time)."""
    policy = scenario.communication
    return (scenario.integrator.method == "rk4" and all(f.thrusters is None for f in scenario.followers)
            and policy.holds_current(scenario.control_period)
            and all(policy.rule(kind).mode.always for kind in LEADER_KINDS))


def lanes_compatible(scenarios: Sequence[Scenario], steps: int | None = None) -> bool:
    """Whether :func:`simulate_many` can run these side by side: one K, T, integrator (RK4) and law
    variant, no thrusters, communication policies that hold the current values, and acyclic graphs or
    cyclic ones with one Jacobi sweep count."""
    first = scenarios[0]
    if not all(_lanes_can_run(sc) for sc in scenarios):
        return False
    K = {sc.steps if steps is None else int(steps) for sc in scenarios}
    same = all(sc.control_period == first.control_period and sc.integrator == first.integrator
               and sc.law(0).frame_consistent == first.law(0).frame_consistent for sc in scenarios)
    acyclic = {sc.graph.is_acyclic for sc in scenarios}
    sweeps = {sc.graph.jacobi_sweeps() for sc in scenarios}
    return (len(K) == 1 and same and first.integrator.method == "rk4"
            and (acyclic == {True} or (acyclic == {False} and len(sweeps) == 1)))


def simulate_many(scenarios: Sequence[Scenario], *, steps: int | None = None,
                  record: str = "metrics") -> list[SimulationResult]:
    """Several scenarios side by side, their followers one set of lanes (:func:`lanes_compatible`).

    Each result is bit for bit what :func:`simulate` gives for its scenario
    alone. A DivergenceError of any follower stops them all (run the points
    alone then, to know which one diverged).
    """
    if record not in RECORD_MODES:
        raise ValueError(f"record: unknown {record!r}, expected one of {RECORD_MODES}")
    if not scenarios or not lanes_compatible(scenarios, steps):
        raise ValueError("scenarios: not of one shape (see lanes_compatible)")
    K = scenarios[0].steps if steps is None else int(steps)
    with _no_cyclic_gc(), _lanes_errstate():
        return _simulate_lanes(scenarios, K, None, record == "all", True, [None] * len(scenarios))


def _lanes_errstate() -> np.errstate:
    # a diverging lane overflows to inf and nan silently, as Python's floats
    # do, until the state check names it (NumPy would also warn)
    return np.errstate(over="ignore", invalid="ignore")


@contextmanager
def _no_cyclic_gc() -> Iterator[None]:
    # The kernels allocate millions of short-lived tuples, none of them
    # cyclic: the cyclic garbage collector would only spend time on them.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _shape(name: str, rows: int, n: int) -> tuple[int, ...]:
    if name in VECTOR_SERIES:
        return (rows, n, 3)
    if name in SCALAR_SERIES:
        return (rows, n)
    return (rows, 3)


OnBlock = Callable[[int, dict[str, NDArray[np.float64]]], None]


class _Recorder:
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


def _simulate(
    scenario: Scenario, K: int, progress: Callable[[int, int], None] | None,
    record_all: bool, keep: bool, on_block: OnBlock | None,
) -> SimulationResult:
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
    names = [f.name for f in scenario.followers]
    # the communication policy: what each follower's receivers hold of its q(eta), q(vbar), alpha, alpha_dot
    policy = scenario.communication
    gates = {kind: [EventGate(policy.rule(kind), T) for _ in range(n)] for kind in TOPIC_KINDS}
    g_qe, g_qv, g_al, g_ald = (gates[kind] for kind in TOPIC_KINDS)
    # alpha that goes out every tick is held as it is: no gate on the per-step path, K messages each
    alpha_gated = not (policy.alpha.holds_current(T) and policy.alpha_dot.holds_current(T)
                       and policy.alpha.mode.always and policy.alpha_dot.mode.always)

    # what the followers with b_i > 0 hold of p0, p0_dot (every tick: the value itself)
    g_p0, g_p0d = EventGate(policy.p0, T), EventGate(policy.p0_dot, T)
    # what each controller holds of its own q: what its rules send, or (own_q current) the quantizer's output
    own_current = policy.own_q == "current"

    def send_alpha(i: int, al: tuple[Vec3, Vec3]) -> tuple[Vec3, Vec3]:
        return g_al[i].offer(k, al[0]), g_ald[i].offer(k, al[1])

    rec = _Recorder(VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES if record_all else METRICS_SERIES,
                    K, n, T, keep, on_block)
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
        p0_held, p0_dot_held = g_p0.offer(k, p0), g_p0d.offer(k, p0_dot)
        q = []
        own_q = []
        for i in followers:
            s = states[i]
            eta = (s[0], s[1], s[2])
            v = (s[3], s[4], s[5])
            vbar = earth_velocity_kernel(s[2], v)
            try:
                qe, qv = quants[i](eta, vbar)
            except QuantizerError as exc:
                raise DivergenceError(f"{names[i]}: quantizer at step {k} (t = {t:g} s): {exc}") from exc
            # what the controllers (its own and its out-neighbours') hold
            qi = (g_qe[i].offer(k, qe), g_qv[i].offer(k, qv))
            q.append(qi)
            own_q.append((qe, qv) if own_current else qi)
            put_eta(eta)
            if record_all:
                put_v(v)
                put_vbar(vbar)
            put_qe(qi[0])
            put_qv(qi[1])
        errs = [
            laws[i].tracking_errors(own_q[i][0], own_q[i][1], [q[j] for j in neighbours[i]], p0_held, p0_dot_held)
            for i in followers
        ]
        e1 = [e[0] for e in errs]
        alphas = neighbour_alpha(laws, neighbours, order, sweeps, e1, [e[1] for e in errs],
                                 send_alpha if alpha_gated and order is not None else None)
        if alpha_gated and order is None:
            # a graph with cycles holds the current alpha (the scenario allows no other rule there):
            # the gates only count what the final sweep sent
            for i in followers:
                send_alpha(i, alphas[i])
        put_th(thetahat)
        put_p0(p0)
        put_p0d(p0_dot)
        # Each follower's control uses values of t_k only, so controlling and
        # integrating follower by follower computes what "all controls, then
        # all plants" would, bit for bit.
        for i in followers:
            qi = own_q[i]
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
        if k + 1 - rec.k0 == BLOCK_ROWS or k == K - 1:
            rec.flush(k + 1)
        if progress is not None and (k % every == 0 or k == K - 1):
            progress(k + 1, K)

    return SimulationResult(
        scenario=scenario, t=np.arange(K, dtype=np.float64) * T, series=rec.series,
        final_state=np.asarray(states, dtype=np.float64),
        quantizer_memory=[qz.memory() for qz in quants],
        messages={kind: np.array([g.messages if alpha_gated or kind.startswith("q_") else K for g in gates[kind]],
                                 dtype=np.int64) for kind in TOPIC_KINDS},
        leader_messages={"p0": g_p0.messages, "p0_dot": g_p0d.messages},
    )


def _simulate_lanes(
    scenarios: Sequence[Scenario], K: int, progress: Callable[[int, int], None] | None,
    record_all: bool, keep: bool, on_blocks: Sequence[OnBlock | None],
) -> list[SimulationResult]:
    """The loop of :func:`_simulate` with every follower of every scenario a lane (fleet_core.lanes)."""
    first = scenarios[0]
    T = first.control_period
    spec = first.integrator
    followers = [f for sc in scenarios for f in sc.followers]
    names = [f.name for f in followers]
    L = len(followers)
    counts = [sc.N for sc in scenarios]
    offsets = np.cumsum([0] + counts).tolist()
    law = FleetLaw([sc.law(i) for sc in scenarios for i in range(sc.N)], [sc.graph for sc in scenarios])
    plant = FleetPlant([f.plant for f in followers])
    quant = FleetQuantizer([StateQuantizer(f.quantizer) for f in followers], names)
    x = tuple(np.array([(tuple(f.eta0) + tuple(f.v0))[c] for f in followers], dtype=np.float64)
              for c in range(6))
    thetahat = np.array([f.thetahat0 for f in followers], dtype=np.float64)
    one_leader = all(sc.leader == first.leader for sc in scenarios)
    recorded = VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES if record_all else METRICS_SERIES
    recs = [_Recorder(recorded, K, sc.N, T, keep, cb) for sc, cb in zip(scenarios, on_blocks)]
    # one block of rows of every lane: (rows, 3, L), (rows, L); the leader's (rows, scenarios, 3)
    blk = {name: np.empty((BLOCK_ROWS, 3, L) if name in VECTOR_SERIES else (BLOCK_ROWS, L)
                          if name in SCALAR_SERIES else (BLOCK_ROWS, len(scenarios), 3)) for name in recorded}
    every = max(1, K // 100)
    k0 = 0
    # messages per lane of each kind, each lane under its own scenario's rule
    counters = [LaneMessages([sc.communication.rule(kind) for sc in scenarios for _ in range(sc.N)], T)
                for kind in TOPIC_KINDS]

    for k in range(K):
        t = sample_time(k, T)
        p0s = [(first.leader.p0(t), first.leader.p0_dot(t))] if one_leader \
            else [(sc.leader.p0(t), sc.leader.p0_dot(t)) for sc in scenarios]
        p = np.array([a + b for a, b in p0s], dtype=np.float64).T  # (6, 1 or scenarios)
        if not one_leader:
            p = np.repeat(p, counts, axis=1)
        vbar = earth_velocity_lanes(x)
        z = np.vstack((x[0], x[1], x[2], vbar[0], vbar[1], vbar[2]))
        q = quant(z, k, t)
        e = law.tracking_errors(q, p)
        al = law.virtual_control(e)
        out = law.control(q, e, al, thetahat)
        for counter, value in zip(counters, (q[:3], q[3:], al[:3], al[3:])):
            counter.offer(k, value)
        r = k - k0
        rows: dict[str, Any] = {"eta": z[:3], "q_eta": q[:3], "q_vbar": q[3:], "tau": out.tau, "thetahat": thetahat}
        if record_all:
            rows.update(v=x[3:], vbar=z[3:], e1=e[:3], alpha=al[:3], alpha_dot=al[3:], e2=out.e2,
                        thetahat_dot=out.thetahat_dot)
        for name, value in rows.items():
            blk[name][r] = value
        blk["p0"][r] = [a for a, _ in p0s]
        blk["p0_dot"][r] = [b for _, b in p0s]
        thetahat = thetahat + T * out.thetahat_dot
        x = plant.step(x, out.tau, t, T, spec)
        require_finite_lanes(x, names, k, t)
        if r + 1 == BLOCK_ROWS or k == K - 1:
            for s, rec in enumerate(recs):
                lo, hi = offsets[s], offsets[s + 1]
                rec.store(k + 1, {
                    name: (b[:r + 1, :, lo:hi].transpose(0, 2, 1) if name in VECTOR_SERIES
                           else b[:r + 1, lo:hi] if name in SCALAR_SERIES
                           else b[:r + 1, 0 if one_leader else s])
                    for name, b in blk.items()})
            k0 = k + 1
        if progress is not None and (k % every == 0 or k == K - 1):
            progress(k + 1, K)

    final = np.stack(x, axis=1)
    memory = quant.memory()
    return [SimulationResult(
        scenario=sc, t=np.arange(K, dtype=np.float64) * T, series=rec.series,
        final_state=final[offsets[s]:offsets[s + 1]].copy(), quantizer_memory=memory[offsets[s]:offsets[s + 1]],
        messages={kind: c.messages[offsets[s]:offsets[s + 1]].copy() for kind, c in zip(TOPIC_KINDS, counters)},
        leader_messages={kind: K for kind in LEADER_KINDS},  # lanes run a leader that sends every tick
    ) for s, (sc, rec) in enumerate(zip(scenarios, recs))]

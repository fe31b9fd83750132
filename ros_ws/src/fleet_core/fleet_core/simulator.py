"""In-process simulator of a whole scenario (INTERPRETATION section 6).

At ``t_k = k T``: sample eta(t_k) and vbar(t_k); quantize (the hysteresis
memory advances one sample); every controller computes e1, alpha, tau from
quantized values only; ``thetahat_(k+1) = thetahat_k + T thetahat_dot_k``
(explicit Euler); each plant integrates [t_k, t_(k+1)] with tau_k held.

It is built from the very kernels the ROS nodes call, in the same order of
floating-point operations, so a distributed lockstep run of a scenario
reproduces this one bit for bit.

What a run records is fleet_core.sim_record; the same loop with every
follower a NumPy lane is fleet_core.simulate_lanes (both re-exported here).
"""

from __future__ import annotations

__all__ = ["BLOCK_ROWS", "LANES_MIN_FOLLOWERS", "LEADER_SERIES", "METRICS_SERIES", "RECORD_MODES", "SCALAR_SERIES",
           "VECTOR_SERIES", "SimulationResult", "lanes_compatible", "neighbour_alpha", "sample_time", "simulate",
           "simulate_many"]

from array import array
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ._validate import Vec3
from .communication import TOPIC_KINDS, EventGate
from .controller import ZERO3, FollowerLaw
from .errors import DivergenceError, QuantizerError
from .integrators import integrate_period
from .quantizers import StateQuantizer
from .scenario import Scenario
from .sim_record import (BLOCK_ROWS, LEADER_SERIES, METRICS_SERIES, RECORD_MODES, SCALAR_SERIES, VECTOR_SERIES,
                         OnBlock, Recorder, SimulationResult, sample_time)
from .simulate_lanes import lanes_can_run, lanes_compatible, lanes_errstate, no_cyclic_gc, simulate_lanes, simulate_many
from .vessel import State6, earth_velocity_kernel, require_finite_state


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
    with no_cyclic_gc(), lanes_errstate():
        if lanes and lanes_can_run(scenario):
            return simulate_lanes([scenario], K, progress, record == "all", keep, [on_block])[0]
        return _simulate(scenario, K, progress, record == "all", keep, on_block)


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

    rec = Recorder(VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES if record_all else METRICS_SERIES,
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



"""The in-process simulator with every follower of one or more scenarios a lane (fleet_core.lanes).

The loop of fleet_core.simulator on NumPy lanes: the same bits, one Python
operation per fleet instead of one per follower; :func:`simulate_many` runs a
study's points side by side.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from .communication import LEADER_KINDS, TOPIC_KINDS
from .lanes import FleetLaw, FleetPlant, FleetQuantizer, LaneMessages, earth_velocity_lanes, require_finite_lanes
from .quantizers import StateQuantizer
from .scenario import Scenario
from .sim_record import (BLOCK_ROWS, LEADER_SERIES, METRICS_SERIES, RECORD_MODES, SCALAR_SERIES, VECTOR_SERIES,
                         OnBlock, Recorder, SimulationResult, sample_time)

def lanes_can_run(scenario: Scenario) -> bool:
    """RK4, no follower with thrusters (their saturation and lag are stepped one follower at a time), and a
    communication policy whose receivers hold the current values (a held value is stepped one at a time)."""
    policy = scenario.communication
    return (scenario.integrator.kind.lanes and all(f.thrusters is None for f in scenario.followers)
            and policy.holds_current(scenario.control_period)
            and all(policy.rule(kind).mode.always for kind in LEADER_KINDS))


def lanes_compatible(scenarios: Sequence[Scenario], steps: int | None = None) -> bool:
    """Whether :func:`simulate_many` can run these side by side: one K, T, integrator (RK4) and law
    variant, no thrusters, communication policies that hold the current values, and acyclic graphs or
    cyclic ones with one Jacobi sweep count."""
    first = scenarios[0]
    if not all(lanes_can_run(sc) for sc in scenarios):
        return False
    K = {sc.steps if steps is None else int(steps) for sc in scenarios}
    same = all(sc.control_period == first.control_period and sc.integrator == first.integrator
               and sc.law(0).frame_consistent == first.law(0).frame_consistent for sc in scenarios)
    acyclic = {sc.graph.is_acyclic for sc in scenarios}
    sweeps = {sc.graph.jacobi_sweeps() for sc in scenarios}
    return (len(K) == 1 and same and first.integrator.kind.lanes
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
    with no_cyclic_gc(), lanes_errstate():
        return simulate_lanes(scenarios, K, None, record == "all", True, [None] * len(scenarios))


def lanes_errstate() -> np.errstate:
    # a diverging lane overflows to inf and nan silently, as Python's floats
    # do, until the state check names it (NumPy would also warn)
    return np.errstate(over="ignore", invalid="ignore")


@contextmanager
def no_cyclic_gc() -> Iterator[None]:
    # The kernels allocate millions of short-lived tuples, none of them
    # cyclic: the cyclic garbage collector would only spend time on them.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def simulate_lanes(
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
    recs = [Recorder(recorded, K, sc.N, T, keep, cb) for sc, cb in zip(scenarios, on_blocks)]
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

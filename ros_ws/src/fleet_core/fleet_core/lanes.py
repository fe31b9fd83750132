"""The followers of one or more scenarios as lanes: NumPy arrays holding one value per follower.

The kernels of fleet_core (:func:`fleet_core.vessel.rhs_kernel`, the RK4 of
:func:`fleet_core.integrators.integrate_period`,
:func:`fleet_core.vessel.earth_velocity_kernel`,
:meth:`fleet_core.controller.FollowerLaw.control`) are plain arithmetic on
their arguments. Fed arrays of one value per follower, with sin and cos
applied per lane, they perform lane by lane the IEEE operations they perform
on one follower's floats, in the same order: NumPy's elementwise +, -, * and
/ round exactly as Python's do, there is no fused multiply-add and no
reassociation in elementwise code, and sin/cos are math's (libm), per lane
(NumPy's own may differ by an ulp on some CPUs). So the lanes compute the
very bits the one-follower kernels compute, with one Python operation per
fleet instead of one per follower: this is what makes a hundred followers,
or a study's points run side by side, cheap.

What is not a kernel call is written here for lanes and checked bitwise
against the one-follower code (tests/test_core_simulator.py runs every
scenario both ways, tests/test_core_quantizers.py the quantizers): the sums
over in-neighbours of (22), (24) and (26), done slot by slot in the kernels'
order, and the hysteresis quantizer, its "no transition" test and its walks
from level to level (found by bisection of its rising tables). The other
quantizer kinds are left to each component's own object.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .communication import EventRule
from .controller import FollowerLaw
from .errors import DivergenceError, QuantizerError
from .graph import CommunicationGraph
from .integrators import IntegratorSpec, Plant, integrate_period
from .quantizers import HysteresisQuantizer, IdentityQuantizer, StateQuantizer
from .signals import SinusoidSignal
from .vessel import VesselModel, earth_velocity_kernel, require_finite_state, rhs_kernel

Lanes = NDArray[np.float64]


def lanes_cos(x: Any) -> Any:
    """math.cos per lane (NumPy's own cos may differ from libm's by an ulp on some CPUs)."""
    return np.fromiter(map(math.cos, x.tolist()), np.float64, len(x))


def lanes_sin(x: Any) -> Any:
    """math.sin per lane."""
    return np.fromiter(map(math.sin, x.tolist()), np.float64, len(x))


def _lanes(values: Sequence[float]) -> Lanes:
    return np.array(values, dtype=np.float64)


def _stack(items: Sequence[Any]) -> Any:
    """Equal-shaped nests of tuples of floats -> the same nest with a lane array at each leaf."""
    first = items[0]
    if isinstance(first, tuple):
        return tuple(_stack([it[j] for it in items]) for j in range(len(first)))
    return _lanes(items)


class FleetPlant:
    """The plants as lanes; :meth:`step` is ``integrate_period`` of every follower at once (RK4)."""

    def __init__(self, plants: Sequence[Plant]) -> None:
        models = [p.model for p in plants]
        model: Any = VesselModel(
            M=_stack([m.M for m in models]), coriolis=_stack([m.coriolis for m in models]),
            d11=_stack([m.d11 for m in models]), d=_stack([m.d for m in models]),
        )
        minv: Any = _stack([p._minv for p in plants])  # type: ignore[attr-defined]  # what each plant uses
        theta: Any = _lanes([p.theta for p in plants])
        self._rhs = rhs_kernel(model, minv, theta, cos=lanes_cos, sin=lanes_sin)
        first = plants[0].disturbance
        # one xi(t) for every follower (the usual case) broadcasts as floats
        self.disturbance: Any = first if all(p.disturbance == first for p in plants) \
            else _LaneSignal([p.disturbance for p in plants])

    def step(self, state: Sequence[Lanes], tau: Sequence[Lanes], t: float, period: float,
             spec: IntegratorSpec) -> tuple[Lanes, ...]:
        out: Any = integrate_period(self, state, tau, t, period, spec)  # type: ignore[arg-type]
        return tuple(out)


class _LaneSignal:
    """xi(t) of followers with different disturbances: the lanes of their values."""

    def __init__(self, signals: Sequence[SinusoidSignal]) -> None:
        self.signals = list(signals)

    def value(self, t: float) -> tuple[Lanes, Lanes, Lanes]:
        values = [sig.value(t) for sig in self.signals]
        return (_lanes([v[0] for v in values]), _lanes([v[1] for v in values]), _lanes([v[2] for v in values]))


def require_finite_lanes(state: Sequence[Lanes], names: Sequence[str], k: int, t: float) -> None:
    """:func:`fleet_core.vessel.require_finite_state` of every lane (the first failing one raises)."""
    s0, s1, s2, s3, s4, s5 = state
    total = s0 + s1 + s2 + s3 + s4 + s5  # the one-follower check's sum, per lane
    if not np.isfinite(total).all():
        for i in np.flatnonzero(~np.isfinite(total)).tolist():
            require_finite_state(tuple(float(c[i]) for c in state), names[i], k, t)  # type: ignore[arg-type]


def earth_velocity_lanes(state: Sequence[Lanes]) -> tuple[Lanes, Lanes, Lanes]:
    """vbar = J(psi) v of every lane (:func:`fleet_core.vessel.earth_velocity_kernel`)."""
    out: Any = earth_velocity_kernel(state[2], (state[3], state[4], state[5]),  # type: ignore[arg-type]
                                     cos=lanes_cos, sin=lanes_sin)
    return out  # type: ignore[no-any-return]


class _Slots:
    """The in-neighbour sums of the kernels, slot by slot: slot j adds the j-th in-neighbour's term.

    ``lanes[j]`` are the lanes with more than j in-neighbours, ``of[j]`` their
    j-th in-neighbour's lane, ``weight[j]`` its a_ik: the same terms, added in
    the same order, as the kernels' loops over ``in_weights``.
    """

    def __init__(self, neighbours: Sequence[Sequence[tuple[int, float]]], among: Sequence[int]) -> None:
        depth = max((len(neighbours[i]) for i in among), default=0)
        self.lanes: list[NDArray[np.intp]] = []
        self.of: list[NDArray[np.intp]] = []
        self.weight: list[Lanes] = []
        for j in range(depth):
            rows = [i for i in among if len(neighbours[i]) > j]
            self.lanes.append(np.array(rows, dtype=np.intp))
            self.of.append(np.array([neighbours[i][j][0] for i in rows], dtype=np.intp))
            self.weight.append(_lanes([neighbours[i][j][1] for i in rows]))


class FleetLaw:
    """The followers' laws (20)-(26) as lanes.

    ``graphs`` are the scenarios' graphs, their followers laid out one after
    the other (lane offsets). (24)/(26) run level by level of the topological
    order when every graph is acyclic (a follower's level is one more than its
    in-neighbours' highest), else as ``sweeps`` Jacobi sweeps from zero,
    exactly as :func:`fleet_core.simulator.neighbour_alpha`.
    """

    def __init__(self, laws: Sequence[FollowerLaw], graphs: Sequence[CommunicationGraph]) -> None:
        if len({law.frame_consistent for law in laws}) != 1:
            raise ValueError("laws: one controller variant for all lanes")
        self.n = len(laws)
        neighbours: list[list[tuple[int, float]]] = []
        levels: list[int] = []
        acyclic = all(g.is_acyclic for g in graphs)
        sweeps = {g.jacobi_sweeps() for g in graphs}
        if not acyclic and len(sweeps) != 1:
            raise ValueError("graphs: cyclic graphs in lanes need one Jacobi sweep count")
        self.sweeps = sweeps.pop() if not acyclic else 0
        offset = 0
        for g in graphs:
            nbrs = [[(offset + k, a) for k, a in g.in_neighbours(i)] for i in range(g.N)]
            if acyclic:
                order = g.topological_order()
                assert order is not None
                level = [0] * g.N
                for i in order:
                    level[i] = max((level[k - offset] + 1 for k, _ in nbrs[i]), default=0)
                levels += level
            neighbours += nbrs
            offset += g.N
        for i, law in enumerate(laws):  # the kernels pair in_weights with the neighbours in this order
            if tuple(a for _, a in neighbours[i]) != law.in_weights:
                raise ValueError(f"laws[{i}]: in_weights are not its graph row")
        everyone = list(range(self.n))
        self.slots = _Slots(neighbours, everyone)
        self.levels = [] if not acyclic else [
            (np.array([i for i in everyone if levels[i] == lv], dtype=np.intp),
             _Slots(neighbours, [i for i in everyone if levels[i] == lv]))
            for lv in range(max(levels) + 1)]
        b = _lanes([law.b for law in laws])
        self.b = b
        self.leader_lanes = b != 0.0
        # (6, n): e1 and e1_dot (or alpha and alpha_dot) share each step's operations
        self.cbar1 = np.vstack([_stack([law.cbar1 for law in laws])] * 2)
        self.g = -1.0 / _lanes([law.h for law in laws])  # the kernels' g = -1.0 / h, per lane
        # what control() reads, as lanes: the same numbers, stacked
        self._consts = _stack([law._consts[:-1] for law in laws]) + (laws[0].frame_consistent,)
        self._trig = (lanes_cos, lanes_sin)

    def tracking_errors(self, q: Lanes, p: Lanes) -> Lanes:
        """(22) of every lane: ``q`` (6, n) is q(eta) over q(vbar), ``p`` p0 over p0_dot ((6, 1) or (6, n))."""
        with np.errstate(all="ignore"):  # b (q - p) of the lanes with b = 0 is computed, then not used
            e = np.where(self.leader_lanes, self.b * (q - p), 0.0)
        s = self.slots
        for rows, of, a in zip(s.lanes, s.of, s.weight):
            e[:, rows] = e[:, rows] + a * (q[:, rows] - q[:, of])
        return e

    def virtual_control(self, e: Lanes) -> Lanes:
        """(24), (26) of every lane: alpha over alpha_dot (6, n) from e1 over e1_dot."""
        base = self.cbar1 * e
        if self.levels:
            out = np.zeros_like(e)
            for rows, s in self.levels:
                acc = base
                for r, of, a in zip(s.lanes, s.of, s.weight):
                    acc = acc.copy() if acc is base else acc
                    acc[:, r] = acc[:, r] - a * out[:, of]
                out[:, rows] = self.g[rows] * acc[:, rows]
            return out
        cur = np.zeros_like(e)
        s = self.slots
        for _ in range(self.sweeps):
            acc = base.copy()
            for r, of, a in zip(s.lanes, s.of, s.weight):
                acc[:, r] = acc[:, r] - a * cur[:, of]
            cur = self.g * acc
        return cur

    def control(self, q: Lanes, e1: Lanes, al: Lanes, thetahat: Lanes) -> Any:
        """(20), (21), (23), (25) of every lane: :meth:`FollowerLaw.control` on lanes."""
        return FollowerLaw.control(self, q[:3], q[3:], e1[:3], al[:3], al[3:], thetahat)  # type: ignore[arg-type]


def _rising(upper: Lanes, lower: Lanes) -> bool:
    """Both tables non-decreasing from level code 1 on, and upper[m] >= lower[m + 1]."""
    return bool(np.all(np.diff(upper[1:]) >= 0) and np.all(np.diff(lower[1:]) >= 0)
                and np.all(upper[1:-1] >= lower[2:]))


#: A walk that leaves the tables (x beyond the largest level a float holds).
_BEYOND = np.iinfo(np.int64).max // 4


class _HysteresisLanes:
    """The hysteresis components of one (chi0, delta) as lanes: codes, and each object's table size.

    A HysteresisQuantizer grows its level tables as its walks need them
    (``_grow(2 m + 2)`` when at code m, ``m + 1 >= len``) and raises
    QuantizerError when a level would overflow a float. The tables' values do
    not depend on the history, so one full table serves every lane; the
    table size of each object does, and it decides when a sample raises: so
    the size each object would have is tracked here, lane by lane.
    """

    def __init__(self, members: NDArray[np.intp], parts: Sequence[HysteresisQuantizer]) -> None:
        self.members = members
        q = HysteresisQuantizer(parts[0].chi0, parts[0].delta)
        levels = q._levels
        try:  # the first level u_J that overflows a float (the quantizer's error names it)
            while True:
                levels[len(levels.values) + 1]
        except QuantizerError as exc:
            self.error = str(exc)
            self.J = len(levels.values) + 1
        q._grow(2 * self.J - 4)  # every code whose entries need levels below u_J
        self.value, self.upper, self.lower = np.array(q._value), np.array(q._upper), np.array(q._lower)
        self.ok = _rising(self.upper, self.lower)
        self.size = np.array([len(p._value) for p in parts], dtype=np.int64)

    def grow(self, start: NDArray[np.int64], end: NDArray[np.int64], lanes: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Visit codes start..end (ascending) of these lanes as the loop does: grow their sizes.

        Returns the lanes whose object would raise QuantizerError on the way.
        """
        failed = np.zeros(len(start), dtype=bool)
        live = lanes.copy()
        while True:
            c = np.maximum(start, self.size - 1)
            g = live & (c <= end)
            if not g.any():
                return failed
            over = g & (c + 2 >= self.J)  # _grow(2 c + 2) needs level u_(c + 2)
            failed |= over
            g &= ~over
            live &= ~over
            self.size = np.where(g, 2 * c + 3, self.size)

    def __call__(self, xs: Lanes, n: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """New level codes of these lanes for samples xs, and the lanes whose object would raise.

        The quantizer's fast path where it applies (no transition fires: the
        same comparisons); else its transition loop, which walks one level at
        a time and never turns back: up from m while ``a > upper[m]`` (then
        ``a > upper[m] >= lower[m + 1]``, no step down follows), down while
        ``a <= lower[m]`` (then ``a <= lower[m] <= upper[m - 1]``, no step up
        follows), through 0 to the other side (decided afresh, as from 0).
        The tables rise with m, so each walk ends at a table index found by
        bisection: the outcome of the same comparisons in a fixed number of
        array operations however far the sample jumped (a sign change of vbar
        crosses dozens of levels).
        """
        value, upper, lower = self.value, self.upper, self.lower
        m = np.abs(n)
        a = np.where(n > 0, xs, -xs)
        inside = (m > 0) & (m < self.size)
        mm = np.where(inside, m, 1)
        stay = inside & (a <= upper[mm]) & np.where(mm > 1, a > lower[mm], a >= lower[1])
        if stay.all():
            return n, np.zeros(len(n), dtype=bool)
        loop = ~stay
        ax = np.abs(xs)
        side = np.where(xs > 0, 1, -1)
        enter = ax > value[1]
        mc = np.minimum(m, len(upper) - 1)
        up = loop & (n != 0) & (a > upper[mc])
        down = loop & (n != 0) & ~up & (a <= lower[mc]) & ((m > 1) | (a < lower[1]))
        m_up = np.searchsorted(upper, a, "left")           # first code with a <= upper
        m_up = np.where(m_up >= len(upper), _BEYOND, m_up)
        m_in = np.searchsorted(upper, ax, "left")          # from 0, on the side of x
        m_in = np.where(m_in >= len(upper), _BEYOND, m_in)
        m_down = np.searchsorted(lower, a, "left") - 1     # last code with lower < a (it stays there if >= 2)
        m_down = np.where(m_down >= 2, m_down, np.where(a >= lower[1], 1, 0))
        m_new = np.where(up, m_up, np.where(down, m_down, m))
        dead = loop & ((n == 0) | (down & (m_new == 0)))
        # the codes the loop visits, for the objects' table sizes: m (up to m_up), then 1 .. m_in
        failed = self.grow(m, np.where(up, m_up, m), loop & (n != 0))
        failed |= self.grow(np.ones_like(m), m_in, dead & enter & ~failed)
        out = np.where(dead, np.where(enter, side * m_in, 0), np.where(n > 0, m_new, -m_new))
        return np.where(loop, out, n), failed


class FleetQuantizer:
    """The followers' six component quantizers as lanes (6, n), memory and all.

    Identity components are copied; hysteresis components run as lanes
    (:class:`_HysteresisLanes`, checked bitwise against the objects); the other
    kinds are each component object's own call. A sample that makes a
    component quantizer raise raises the simulator's DivergenceError of the
    first such follower, as the one-follower path does.
    """

    def __init__(self, quantizers: Sequence[StateQuantizer], names: Sequence[str]) -> None:
        self.quantizers = list(quantizers)
        self.names = list(names)
        self.n = n = len(quantizers)
        self._parts = [q.parts[c] for c in range(6) for q in quantizers]  # lane c * n + i
        identity = np.array([isinstance(p, IdentityQuantizer) for p in self._parts])
        self._codes = np.array([p.memory() for p in self._parts], dtype=np.int64)
        by_spec: dict[tuple[float, float], list[int]] = {}
        for lane, p in enumerate(self._parts):
            if isinstance(p, HysteresisQuantizer):
                by_spec.setdefault((p.chi0, p.delta), []).append(lane)
        self.hyst = []
        for members in by_spec.values():
            group = _HysteresisLanes(np.array(members, dtype=np.intp),
                                     [self._parts[i] for i in members])  # type: ignore[misc]
            if group.ok:  # (else, for a delta too small for rising tables: one by one)
                self.hyst.append(group)
        other = ~identity
        for group in self.hyst:
            other[group.members] = False
        self._other = np.flatnonzero(other)
        self._order = np.arange(6 * n) % n * 6 + np.arange(6 * n) // n  # follower, then component

    def __call__(self, z: Lanes, k: int, t: float) -> Lanes:
        """q of (eta over vbar) (6, n) at step k: q(eta) over q(vbar)."""
        x = z.ravel()
        out = x.copy()  # identity lanes: q(x) = x
        codes = self._codes
        first_failed = None
        for group in self.hyst:
            members = group.members
            n, failed = group(x[members], codes[members])
            if failed.any():
                lanes = members[failed]
                lane = int(lanes[np.argmin(self._order[lanes])])
                if first_failed is None or self._order[lane] < self._order[first_failed[0]]:
                    first_failed = (lane, group.error)
            codes[members] = n
            v = group.value[np.minimum(np.abs(n), len(group.value) - 1)]
            out[members] = np.where(n > 0, v, np.where(n < 0, -v, 0.0))
        todo = self._other
        if first_failed is not None:  # the other kinds' samples of the followers before it still come first
            todo = todo[self._order[todo] < self._order[first_failed[0]]]
        if len(todo):
            self._one_by_one(x, out, todo, k, t)
        if first_failed is not None:
            lane, error = first_failed
            raise DivergenceError(f"{self.names[lane % self.n]}: quantizer at step {k} (t = {t:g} s): {error}")
        return out.reshape(6, self.n)

    def _one_by_one(self, x: Lanes, out: Lanes, todo: NDArray[np.intp], k: int, t: float) -> None:
        """These lanes by their component quantizer objects' own calls, in follower order."""
        todo = todo[np.argsort(self._order[todo])]
        for lane, xv in zip(todo.tolist(), x[todo].tolist()):
            try:
                out[lane] = self._parts[lane](xv)
            except QuantizerError as exc:
                raise DivergenceError(
                    f"{self.names[lane % self.n]}: quantizer at step {k} (t = {t:g} s): {exc}") from exc

    def memory(self) -> list[list[int]]:
        """Each follower's six level codes (StateQuantizer.memory), written back into its objects."""
        for lane, p in enumerate(self._parts):
            if isinstance(p, HysteresisQuantizer):
                p.restore(int(self._codes[lane]))
        return [q.memory() for q in self.quantizers]


class LaneMessages:
    """What :class:`fleet_core.communication.EventGate` counts, for every lane at once (one rule per lane), under
    rules whose receivers hold the current value (``EventRule.holds_current``: every tick, or on change with no
    minimum gap; the only rules lanes run)."""

    def __init__(self, rules: Sequence[EventRule], period: float) -> None:
        bad = [rule for rule in rules if not rule.holds_current(period)]
        if bad:
            raise ValueError(f"rules: lanes run only rules that hold the current value, got {bad[0]}")
        lanes = len(rules)
        self.every = np.array([rule.mode.always for rule in rules], dtype=bool)
        self.all_every = bool(self.every.all())
        self.heartbeat = np.array([rule.ticks(period)[0] for rule in rules], dtype=np.int64)
        self.beats = bool(self.heartbeat.any())
        self.last: Lanes | None = None
        self.sent_at = np.zeros(lanes, dtype=np.int64)
        self.messages = np.zeros(lanes, dtype=np.int64)

    def offer(self, k: int, x: Lanes) -> None:
        """Tick ``k``'s values of every lane, (3, lanes)."""
        if self.all_every:
            self.messages += 1
            return
        if self.last is None:
            send = np.ones(self.messages.shape, dtype=bool)
        else:
            send = (x != self.last).any(axis=0)
            send |= self.every
            if self.beats:
                send |= (self.heartbeat > 0) & (k - self.sent_at >= self.heartbeat)
        self.messages += send
        self.sent_at[send] = k
        # unsent lanes equal their last value sent (no change): the current values stand for both
        self.last = np.array(x)

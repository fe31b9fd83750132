"""Invariants (b) and (d) of a free-running run, from its bag alone.

* (b) replays each quantizer over every plant sample, with its memory, and
  checks that every published q is the quantizer's value at the sample it is
  stamped with, and replays the communication policy's rule for the kind
  (fleet_core.communication; the tick of a sample is its stamp // T): every
  message is one the rule sends (an event, a heartbeat, never before the
  minimum inter-event time) and no message the rule sends is missing; a
  message repeated with its stamp and value (the best-effort start,
  fleet_ros.prestart) is one message;
* (d) recomputes, from exactly the inputs each controller held, every e1, alpha,
  alpha_dot, e2, tau, thetahat, thetahat_dot and kappa with the
  :mod:`fleet_core.controller` kernels, bit for bit, and the thetahat chain
  (explicit Euler over the real interval between ticks); alpha and alpha_dot
  as (b) does q: the rule replayed over the controller's ticks gives exactly
  the messages recorded; a tick that used a message sent inside its sender's
  down window (a respawn, fleet_analysis.restarts) which the bag lacks is
  named not verifiable, not failed: its thetahat is checked and the chain
  goes on from the thetahat_dot it recorded;
* (p) the leader's messages: every p0, p0_dot is the trajectory at its stamp,
  bit for bit, and none came sooner than its rule's minimum inter-event time
  after the one before (the leader's ticks are not recorded, so a missing
  event of the leader is not detectable here: its followers' (d) shows what
  they held).

Definitions: fleet_core.timing and README "Free-running mode".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from fleet_core.communication import ON_BOARD_RULE, CommunicationPolicy, EventGate, EventRule, free_running_policy
from fleet_core.errors import QuantizerError
from fleet_core.quantizers import StateQuantizer
from fleet_core.timing import NS, ns_to_seconds, seconds_to_ns

from .free_load import ControllerTicks, FreeRun, Stream
from .invariants import InvariantResult
from .restarts import in_down_window

#: No violation found.
NO_VIOLATION = 2**62


def check_quantizers(run: FreeRun) -> tuple[InvariantResult, dict[str, dict[str, int]], int]:
    """(b) every published q is the quantizer (with memory) at its sample; no change unpublished.

    Returns the result, the message counts per follower, and the fleet time of
    the first violation (NO_VIOLATION when none).
    """
    problems: list[tuple[int, str]] = []
    counts: dict[str, dict[str, int]] = {}
    policy = run_policy(run)
    for i, ns in enumerate(run.names):
        eta, vbar = run.streams[f"/{ns}/eta"], run.streams[f"/{ns}/vbar"]
        if not np.array_equal(eta.stamps, vbar.stamps):
            odd = np.setxor1d(eta.stamps, vbar.stamps)
            problems.append((int(odd[0]), f"{ns}: eta and vbar samples are not stamped alike "
                                          f"(first at {odd[0] / NS:.6f} s)"))
            continue
        quant = StateQuantizer(run.scenario.followers[i].quantizer)
        # a respawned quantizer: the samples while it was down are not replayed; at its first sample the replay
        # restarts from the memory it resumed from, its rules afresh (fleet_analysis.restarts)
        eta, vbar, restore_at = _without_down_windows(run, ns, eta, vbar)
        cuts = [0, *sorted(restore_at), len(eta.stamps)]
        ref_e = np.empty_like(eta.values)
        ref_v = np.empty_like(vbar.values)
        diverged = False
        for j, (e, v) in enumerate(zip(eta.values.tolist(), vbar.values.tolist())):
            if j in restore_at:
                quant.restore(restore_at[j])
            try:
                qe, qv = quant(tuple(e), tuple(v))
            except QuantizerError as exc:  # the state left every level: the run diverged here
                problems.append((int(eta.stamps[j]), f"{ns}: the run diverged at {eta.stamps[j] / NS:.6f} s "
                                                     f"(quantizer: {exc}); replayed up to there"))
                eta, vbar = Stream(eta.stamps[:j], eta.values[:j]), Stream(vbar.stamps[:j], vbar.values[:j])
                ref_e, ref_v = ref_e[:j], ref_v[:j]
                diverged = True
                cuts = [c for c in cuts if c < j] + [j]
                break
            ref_e[j], ref_v[j] = qe, qv
        c: dict[str, int] = {"samples": len(eta.stamps)}
        local = [("q_eta_local", ref_e), ("q_vbar_local", ref_v)] if policy.own_q == "current" else []
        for leaf, ref in (("q_eta", ref_e), ("q_vbar", ref_v), *local):
            topic = f"/{ns}/{leaf}"
            pub = run.streams[topic]
            if diverged:  # up to there
                keep = pub.stamps < (eta.stamps[-1] + 1 if len(eta.stamps) else 0)
                pub = Stream(pub.stamps[keep], pub.values[keep])
            idx = np.minimum(np.searchsorted(eta.stamps, pub.stamps), max(len(eta.stamps) - 1, 0))
            found = (eta.stamps[idx] == pub.stamps) if len(eta.stamps) else np.zeros(len(pub.stamps), bool)
            if not found.all():
                j = int(np.flatnonzero(~found)[0])
                problems.append((int(pub.stamps[j]), f"{topic}: {int((~found).sum())} message(s) stamped with no "
                                                     f"plant sample (first at {pub.stamps[j] / NS:.6f} s)"))
            wrong = found & (ref[idx].view(np.uint64) != pub.values.view(np.uint64)).any(axis=1)
            if wrong.any():
                j = int(np.flatnonzero(wrong)[0])
                problems.append((int(pub.stamps[j]), f"{topic} at {pub.stamps[j] / NS:.6f} s: published "
                                                     f"{pub.values[j].tolist()}, the quantizer gives "
                                                     f"{ref[idx[j]].tolist()} ({int(wrong.sum())} such)"))
            changed = np.ones(len(ref), dtype=bool)
            changed[1:] = (ref[1:] != ref[:-1]).any(axis=1)
            rule = ON_BOARD_RULE if leaf.endswith("_local") else policy.rule(leaf)
            sent, heartbeats = replay_segments(rule, run, eta.stamps, ref, cuts)
            c[f"{leaf}_messages"] = _unique_count(pub)
            c[f"{leaf}_changes"] = int(changed.sum())
            c[f"{leaf}_heartbeats"] = heartbeats
            problems += compare_events(topic, eta.stamps[sent], pub)
        counts[ns] = c
    problems.sort()
    return InvariantResult(
        "(b) quantizer replay (free-running)", not problems,
        f"every published q is the quantizer's value at its sample, with memory, and the messages are exactly "
        f"those the {policy.preset} policy's rules send"
        if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
    ), counts, problems[0][0] if problems else NO_VIOLATION


def run_policy(run: FreeRun) -> CommunicationPolicy:
    """The policy the run's nodes applied: the scenario's, with the free_running q overrides (fleet_bringup)."""
    fr = run.scenario.free_running
    return free_running_policy(run.scenario.communication, fr.publish, fr.heartbeat_period)


class _Replayed:
    """A rule replayed over a sender's ticks: which ticks sent, and how many only for the heartbeat."""

    def __init__(self, sent: list[int], heartbeats: int) -> None:
        self.sent_at_index = np.array(sent, dtype=np.intp)
        self.heartbeats = heartbeats


def replay_rule(rule: EventRule, run: FreeRun, stamps: NDArray[np.int64], values: NDArray[np.float64]) -> _Replayed:
    """Replay ``rule`` over a sender's ticks (stamps [ns], tick = stamp // T) with the values it had then."""
    gate = EventGate(rule, run.scenario.control_period)
    period_ns = run.scenario.period_ns
    sent = []
    for j, (t, x) in enumerate(zip(stamps.tolist(), values.tolist())):
        gate.offer(t // period_ns, (x[0], x[1], x[2]))
        if gate.sent:
            sent.append(j)
    return _Replayed(sent, gate.heartbeats)


def replay_segments(rule: EventRule, run: FreeRun, stamps: NDArray[np.int64], values: NDArray[np.float64],
                    cuts: list[int]) -> tuple[NDArray[np.intp], int]:
    """The rule replayed afresh on each segment [cuts[m], cuts[m+1]) (a respawned sender's gate starts anew):
    the indices of the messages it sends, and its heartbeats."""
    sent: list[NDArray[np.intp]] = []
    heartbeats = 0
    for lo, hi in zip(cuts, cuts[1:]):
        if hi > lo:
            gate = replay_rule(rule, run, stamps[lo:hi], values[lo:hi])
            sent.append(np.asarray(gate.sent_at_index, dtype=np.intp) + lo)
            heartbeats += gate.heartbeats
    return (np.concatenate(sent) if sent else np.zeros(0, dtype=np.intp)), heartbeats


def _without_down_windows(run: FreeRun, ns: str, eta: Stream, vbar: Stream
                          ) -> tuple[Stream, Stream, dict[int, list[int]]]:
    """The plant samples outside the windows in which ``ns``'s quantizer was down, and the index (among those
    kept) at which each respawned process resumed, with its memory."""
    windows = [w for w in run.windows.get(ns, []) if w.node.endswith("/quantizer")]
    if not windows:
        return eta, vbar, {}
    keep = np.ones(len(eta.stamps), dtype=bool)
    for w in windows:
        keep &= ~w.covers(eta.stamps)
    eta_k, vbar_k = Stream(eta.stamps[keep], eta.values[keep]), Stream(vbar.stamps[keep], vbar.values[keep])
    restore_at = {}
    for w in windows:
        if w.end_ns is not None and "memory" in w.state:
            j = int(np.searchsorted(eta_k.stamps, w.end_ns))
            if j < len(eta_k.stamps):
                restore_at[j] = [int(m) for m in w.state["memory"].split()]
    return eta_k, vbar_k, restore_at


def _unique(pub: Stream) -> Stream:
    """The stream with a message repeated with its stamp (a re-send) counted once."""
    if len(pub.stamps) < 2:
        return pub
    keep = np.ones(len(pub.stamps), dtype=bool)
    keep[1:] = pub.stamps[1:] != pub.stamps[:-1]
    return Stream(pub.stamps[keep], pub.values[keep])


def _unique_count(pub: Stream) -> int:
    return len(_unique(pub).stamps)


def compare_events(topic: str, due: NDArray[np.int64], pub: Stream) -> list[tuple[int, str]]:
    """Problems of a topic whose messages should be stamped exactly ``due``: a due message missing, a message
    the rule does not send, a re-send that is not the same value."""
    out: list[tuple[int, str]] = []
    uniq = _unique(pub)
    if len(uniq.stamps) != len(pub.stamps):
        idx, _ = uniq.lookup(pub.stamps)
        odd = (uniq.values[idx].view(np.uint64) != pub.values.view(np.uint64)).any(axis=1)
        if odd.any():
            j = int(np.flatnonzero(odd)[0])
            out.append((int(pub.stamps[j]), f"{topic}: two messages stamped {pub.stamps[j] / NS:.6f} s with "
                                            "different values"))
    missing = due[~np.isin(due, uniq.stamps)]
    if len(missing):
        out.append((int(missing[0]), f"{topic}: the message its rule sends at {missing[0] / NS:.6f} s is not in "
                                     f"the bag ({len(missing)} such)"))
    extra = uniq.stamps[~np.isin(uniq.stamps, due)]
    if len(extra):
        out.append((int(extra[0]), f"{topic}: a message at {extra[0] / NS:.6f} s that its rule does not send "
                                   f"(not an event, not a heartbeat, or sooner than the minimum inter-event "
                                   f"time; {len(extra)} such)"))
    return out


def check_controllers(run: FreeRun) -> tuple[InvariantResult, int, int]:
    """(d) every controller output recomputed from exactly the inputs it held, bit for bit.

    Returns the result, the ticks checked and the fleet time of the first violation.
    """
    from fleet_core.controller import ZERO3

    problems: list[tuple[int, str]] = []
    unverifiable: list[str] = []  # the ticks named as not verifiable (in a down window)
    unchecked: list[str] = []  # what could not be checked from there on (the verdict's NOT checked)
    checked = blind_ticks = 0
    policy = run_policy(run)
    for i, ns in enumerate(run.names):
        ct = run.controllers[ns]
        law = run.scenario.law(i)
        nin = len(ct.topics)
        J = len(ct.ticks)
        held: list[list[tuple[float, float, float]]] = []
        # ticks that used a message published inside its sender's down window which the bag lacks
        blind = np.zeros(J, dtype=bool)
        for c, topic in enumerate(ct.topics):
            s = ct.inputs[:, c]
            vals, absent = _held_values(run, topic, s)
            down = absent & in_down_window(run, topic, s)
            if down.any():
                blind |= down
                j = int(np.flatnonzero(down)[0])
                unverifiable.append(f"/{ns}/controller: {int(down.sum())} tick(s) from {ct.ticks[j] / NS:.3f} s used "
                                    f"{topic} stamped inside its sender's down window ({s[j] / NS:.6f} s), which the "
                                    "bag lacks")
            absent &= ~down
            if absent.any():
                j = int(np.flatnonzero(absent)[0])
                problems.append((int(ct.ticks[j]), f"/{ns}/controller tick {ct.ticks[j] / NS:.6f} s used {topic} "
                                                   f"stamped {s[j]} ns, which is not in the bag"))
                J = min(J, j)
            held.append([tuple(r) for r in vals.tolist()])
        # the outputs recorded (without publish_derived: alpha, alpha_dot and tau; e1, e2, thetahat are derived)
        outs = {leaf: run.streams[f"/{ns}/{leaf}"] for leaf in ("e1", "e2", "thetahat", "tau")
                if f"/{ns}/{leaf}" in run.streams}
        sent_alpha: list[list[float]] = []  # alpha, alpha_dot of every tick, for their rules
        for leaf, st in outs.items():
            n = min(len(st.stamps), J)
            same = st.stamps[:n] == ct.ticks[:n]
            if n < J or not same.all():
                j = int(np.flatnonzero(~same)[0]) if not same.all() else n
                problems.append((int(ct.ticks[j]), f"/{ns}/{leaf}: no output stamped with the tick at "
                                                   f"{ct.ticks[j] / NS:.6f} s of input_stamps"))
                J = min(J, j)
        n_nb = (nin - 2 - (2 if law.b > 0 else 0)) // 4
        rec = {leaf: st.values[:J].tolist() for leaf, st in outs.items()}
        thetahat = run.scenario.followers[i].thetahat0
        prev_t: int | None = None
        prev_dot = 0.0
        chain: list[tuple[float, float, float]] = []  # thetahat, thetahat_dot, kappa of every tick recomputed
        for j in range(J):
            t = int(ct.ticks[j])
            if j in ct.resumes:  # a respawned controller's first tick: thetahat as it resumed, no interval before
                thetahat, prev_t = ct.resumes[j], None
            if prev_t is not None:
                thetahat = thetahat + ns_to_seconds(t - prev_t) * prev_dot
            if blind[j]:
                # its outputs cannot be recomputed; the thetahat it used still can (from the ticks before), and the
                # chain goes on from the thetahat_dot it recorded (the next tick's thetahat checks that)
                if "thetahat" not in rec:
                    unchecked.append(f"/{ns}/controller from {t / NS:.3f} s: a tick not verifiable, and thetahat is "
                                     "not published (publish_derived false): the chain after it cannot be recomputed")
                    break
                th_rec, dot_rec, kappa_rec = rec["thetahat"][j]
                if np.float64(th_rec).view(np.uint64) != np.float64(thetahat).view(np.uint64):
                    problems.append((t, f"/{ns}/thetahat at {t / NS:.6f} s: recorded {rec['thetahat'][j]}, "
                                        f"recomputed thetahat {thetahat}"))
                    break
                # what its own alpha rules saw: the message it sent at the tick, else the last one before
                sent_alpha.append([*_last_sent(run, f"/{ns}/alpha", t), *_last_sent(run, f"/{ns}/alpha_dot", t)])
                chain.append((thetahat, dot_rec, kappa_rec))
                prev_t, prev_dot = t, (dot_rec if ct.adapt is None or ct.adapt[j] else 0.0)
                blind_ticks += 1
                continue
            qe, qv = held[0][j], held[1][j]
            nq = [(held[2 + 4 * m][j], held[3 + 4 * m][j]) for m in range(n_nb)]
            nal = [(held[4 + 4 * m][j], held[5 + 4 * m][j]) for m in range(n_nb)]
            p0, p0d = (held[-2][j], held[-1][j]) if law.b > 0 else (ZERO3, ZERO3)
            e1, e1d = law.tracking_errors(qe, qv, nq, p0, p0d)
            alpha, alpha_dot = law.virtual_control(e1, e1d, nal)
            out = law.control(qe, qv, e1, alpha, alpha_dot, thetahat)
            sent_alpha.append([*alpha, *alpha_dot])
            chain.append((thetahat, out.thetahat_dot, out.kappa))
            tau_off = ct.tau_off is not None and bool(ct.tau_off[j])  # its own q stale: it published tau = 0
            want = {"e1": e1, "e2": out.e2,
                    "thetahat": (thetahat, out.thetahat_dot, out.kappa), "tau": ZERO3 if tau_off else out.tau}
            bad = [leaf for leaf, value in want.items() if leaf in rec
                   if np.array(value, dtype=np.float64).view(np.uint64).tolist()
                   != np.array(rec[leaf][j], dtype=np.float64).view(np.uint64).tolist()]
            if bad:
                problems.append((t, f"/{ns}/{bad[0]} at {t / NS:.6f} s: recorded {rec[bad[0]][j]}, recomputed "
                                    f"{list(want[bad[0]])}"))
                break
            # a blind tick (an input stale, or its tau not heard) does not integrate thetahat: no windup
            prev_t, prev_dot = t, (out.thetahat_dot if ct.adapt is None or ct.adapt[j] else 0.0)
            checked += 1
        # kept for what reads thetahat when the run did not publish it (fleet_analysis.requirements_check)
        run.recomputed_thetahat[ns] = Stream(ct.ticks[:len(chain)].copy(),
                                             np.array(chain, dtype=np.float64).reshape(-1, 3))
        # alpha, alpha_dot: the messages the rules send over the ticks recomputed, bit for bit
        ticks = ct.ticks[:len(sent_alpha)]
        values = np.array(sent_alpha, dtype=np.float64).reshape(-1, 6)
        cuts = [0, *sorted(k for k in ct.resumes if k < len(ticks)), len(ticks)]
        for leaf, cols in (("alpha", slice(0, 3)), ("alpha_dot", slice(3, 6))):
            topic = f"/{ns}/{leaf}"
            sent_at, _ = replay_segments(policy.rule(leaf), run, ticks, values[:, cols], cuts)
            pub = run.streams[topic]
            pub = Stream(pub.stamps[pub.stamps <= (ticks[-1] if len(ticks) else -1)],
                         pub.values[pub.stamps <= (ticks[-1] if len(ticks) else -1)])
            problems += compare_events(topic, ticks[sent_at], pub)
            idx, found = pub.lookup(ticks[sent_at])
            sent_values = values[sent_at][:, cols]
            wrong = found & (pub.values[idx].view(np.uint64) != sent_values.view(np.uint64)).any(axis=1) \
                if len(pub.stamps) else np.zeros(0, dtype=bool)
            if wrong.any():
                j = int(np.flatnonzero(wrong)[0])
                t = int(ticks[sent_at][j])
                problems.append((t, f"{topic} at {t / NS:.6f} s: recorded {pub.values[idx[j]].tolist()}, "
                                    f"recomputed {sent_values[j].tolist()}"))
    problems.sort()
    blind_note = (f"; {blind_ticks} tick(s) in a down window not verifiable ({'; '.join(unverifiable)}): their "
                  "thetahat checked, the chain continued from the thetahat_dot they recorded"
                  if unverifiable else "")
    return InvariantResult(
        "(d) control law from the inputs held (free-running)", not problems,
        f"{checked} controller ticks recomputed bit for bit ("
        + ("tau, e1, e2, thetahat, kappa" if run.scenario.publish_derived else
           "tau; e1, e2, thetahat not published, thetahat stepped over the ticks' times")
        + f"; alpha, alpha_dot exactly the messages the {policy.preset} policy's rules send)" + blind_note
        if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
        details={"unverifiable": unverifiable, "unchecked": unchecked} if unverifiable else {},
    ), checked, problems[0][0] if problems else NO_VIOLATION


def _held_values(run: FreeRun, topic: str, stamps: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The value of the message stamped each of ``stamps`` on ``topic`` (zero for -1, never received), from the
    streams or the messages set aside from a killed controller (fleet_analysis.restarts), and which the bag lacks."""
    stream = run.streams[topic]
    idx, found = stream.lookup(stamps)
    vals = stream.values[idx] if len(stream.stamps) else np.zeros((len(stamps), 3))
    aside = run.set_aside.get(topic)
    if aside is not None and len(aside.stamps):
        aidx, afound = aside.lookup(stamps)
        use = ~found & afound
        vals[use] = aside.values[aidx[use]]
        found = found | afound
    vals[stamps < 0] = 0.0
    return vals, ~found & (stamps >= 0)


def _last_sent(run: FreeRun, topic: str, t: int) -> list[float]:
    """The value of the newest message on ``topic`` stamped at or before ``t`` (zero before the first)."""
    value = run.streams[topic].held_at(np.array([t], dtype=np.int64))[0]
    return [0.0, 0.0, 0.0] if np.isnan(value).any() else [float(v) for v in value]


def check_leader(run: FreeRun) -> tuple[InvariantResult, int]:
    """(p) every p0, p0_dot message is the trajectory at its stamp, none sooner than its rule's minimum gap."""
    problems: list[tuple[int, str]] = []
    policy = run_policy(run)
    trajectory = run.scenario.leader
    period_ns = run.scenario.period_ns
    checked = 0
    for kind, value_at in (("p0", trajectory.p0), ("p0_dot", trajectory.p0_dot)):
        topic = f"/leader/{kind}"
        if topic not in run.streams:
            continue
        pub = run.streams[topic]  # every message, re-sends included, must be the trajectory at its stamp
        if not len(pub.stamps):
            continue
        want = np.array([value_at(ns_to_seconds(t)) for t in pub.stamps.tolist()], dtype=np.float64)
        wrong = (want.view(np.uint64) != pub.values.view(np.uint64)).any(axis=1)
        if wrong.any():
            j = int(np.flatnonzero(wrong)[0])
            problems.append((int(pub.stamps[j]), f"{topic} at {pub.stamps[j] / NS:.6f} s: published "
                                                 f"{pub.values[j].tolist()}, the trajectory gives {want[j].tolist()} "
                                                 f"({int(wrong.sum())} such)"))
        _, gap = policy.rule(kind).ticks(run.scenario.control_period)
        pub = _unique(pub)  # a re-send (same stamp) is one message
        soon = np.flatnonzero(np.diff(pub.stamps // period_ns) < gap)
        if len(soon):
            j = int(soon[0]) + 1
            problems.append((int(pub.stamps[j]), f"{topic}: a message at {pub.stamps[j] / NS:.6f} s sooner than "
                                                 f"the minimum inter-event time after the one before "
                                                 f"({len(soon)} such)"))
        checked += len(pub.stamps)
    problems.sort()
    return InvariantResult(
        "(p) leader messages (free-running)", not problems,
        f"{checked} p0, p0_dot messages are the trajectory at their stamps, bit for bit, none sooner than its "
        "rule's minimum inter-event time (the leader's ticks are not recorded: its followers' (d) shows what they "
        "held)" if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
    ), problems[0][0] if problems else NO_VIOLATION


def truncated_at(run: FreeRun, t_ns: int) -> FreeRun:
    """The run before fleet time ``t_ns``: every stream and every controller tick."""
    streams = {k: Stream(v.stamps[v.stamps < t_ns], v.values[v.stamps < t_ns]) for k, v in run.streams.items()}
    ctrls = {k: ControllerTicks(c.topics, c.ticks[c.ticks < t_ns], c.inputs[c.ticks < t_ns],
                                int(c.stale_ticks), adapt=None if c.adapt is None else c.adapt[c.ticks < t_ns],
                                tau_off=None if c.tau_off is None else c.tau_off[c.ticks < t_ns],
                                resumes=dict(c.resumes))
             for k, c in run.controllers.items()}
    return replace(run, streams=streams, controllers=ctrls, stop_ns=min(run.stop_ns, t_ns), notes=list(run.notes))


#: How long after its stamp a message may reach the bag [s]: a bag cut short holds every message stamped this
#: long before its plants' samples and controllers' ticks end (a message logged late may lie past the cut).
RECORDING_LAG_S = 0.5


def bag_end(run: FreeRun) -> int:
    """The fleet time [ns] up to which a bag cut short holds every message: the earliest last plant sample or
    controller tick, less RECORDING_LAG_S."""
    ends = [int(run.streams[f"/{ns}/eta"].stamps[-1]) if len(run.streams[f"/{ns}/eta"].stamps) else 0
            for ns in run.names]
    ends += [int(ct.ticks[-1]) if len(ct.ticks) else 0 for ct in run.controllers.values()]
    return max(0, min(ends, default=0) - seconds_to_ns(RECORDING_LAG_S))


def check_invariants(run: FreeRun) -> tuple[list[InvariantResult], dict[str, dict[str, int]], FreeRun]:
    """(b), (d) and (p); on a bag cut short, up to where it holds every message; on a bag whose recorder
    reported lost samples, up to the first discrepancy.

    A bag cut short (a killed recorder) ends at a different time on every
    topic: the invariants are evaluated on the run before :func:`bag_end`.
    A recorder starved of CPU loses samples of a depth-1 topic (and of any
    topic when it stalls longer than the history): DDS reports them lost, the
    recorder writes the counts into the bag. Then a discrepancy can be a
    recording gap as well as a fault, so the invariants are evaluated on the
    part of the run before the first one, and the report says where it ends.
    Only losses on a topic the invariants read count (``FreeRun.read_topics``);
    without them every discrepancy fails.
    """
    checked = run
    if run.truncated:
        end = bag_end(run)
        checked = truncated_at(run, end)
        run.checked_until_ns, run.checked_until_why = end, "the bag is cut short"
        run.notes.append(f"the bag is cut short: the invariants are checked up to {end / NS:.3f} s, where it still "
                         f"holds every stream ({RECORDING_LAG_S:g} s before its plants' samples and controllers' "
                         "ticks end)")
    inv_b, counts, tb = check_quantizers(checked)
    inv_d, _, td = check_controllers(checked)
    inv_p, tp = check_leader(checked)
    first = min(tb, td, tp)
    # a sample lost on a topic no invariant reads (e.g. a node's /fleet/connections report) explains nothing
    read_lost = {t: n for t, n in run.lost.items() if t in run.read_topics}
    if run.lost and not read_lost:
        run.notes.append("the recorder reports samples lost only on topics the invariants do not read ("
                         + ", ".join(f"{t} {n}" for t, n in sorted(run.lost.items())) + "): every discrepancy fails")
    if not read_lost or first == NO_VIOLATION:
        return [inv_b, inv_d, inv_p], counts, run
    worst = sorted(read_lost.items(), key=lambda kv: -kv[1])
    lost = (f"{sum(read_lost.values())} on {len(read_lost)} topic(s) the invariants read, most on "
            + ", ".join(f"{t} {n}" for t, n in worst[:3]))
    # A discrepancy the whole run's check did not reach can lie before the first one it found (e.g. (b) stops
    # at a follower whose eta and vbar samples no longer pair up, so a lost q message before that goes unseen):
    # the part before the cut is checked again, and cut again at its own first discrepancy, until it has none.
    # Each pass cuts strictly earlier (the part holds only what is stamped before its cut), so this ends.
    while True:
        cut = truncated_at(checked, first)
        inv_b2, _, tb2 = check_quantizers(cut)
        inv_d2, _, td2 = check_controllers(cut)
        inv_p2, tp2 = check_leader(cut)
        earlier = min(tb2, td2, tp2)
        if earlier >= first:
            break
        first = earlier
    note = (f"incomplete recording: the recorder reports samples lost ({lost}); the first discrepancy, at "
            f"{first / NS:.6f} s, may be one of them, so the invariants are checked up to it")
    for res in (inv_b2, inv_d2, inv_p2):
        res.reason = f"{res.reason} [checked up to {first / NS:.3f} s of {run.stop_ns / NS:.3f} s: incomplete recording]"
    run.notes.append(note)
    run.checked_until_ns, run.checked_until_why = first, "incomplete recording: samples lost"
    return [inv_b2, inv_d2, inv_p2], counts, run

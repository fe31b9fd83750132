"""Invariants (b) and (d) of a free-running run, from its bag alone.

* (b) replays each quantizer over every plant sample, with its memory, and
  checks that every published q is the quantizer's value at the sample it is
  stamped with, and that no change went unpublished;
* (d) recomputes, from exactly the inputs each controller held, every e1, alpha,
  alpha_dot, e2, tau, thetahat, thetahat_dot and kappa with the
  :mod:`fleet_core.controller` kernels, bit for bit, and the thetahat chain
  (explicit Euler over the real interval between ticks).

Definitions: fleet_core.timing and README "Free-running mode".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fleet_core.errors import QuantizerError
from fleet_core.quantizers import StateQuantizer
from fleet_core.timing import NS, ns_to_seconds

from .free_load import ControllerTicks, FreeRun, Stream
from .invariants import InvariantResult

#: No violation found.
NO_VIOLATION = 2**62


def check_quantizers(run: FreeRun) -> tuple[InvariantResult, dict[str, dict[str, int]], int]:
    """(b) every published q is the quantizer (with memory) at its sample; no change unpublished.

    Returns the result, the message counts per follower, and the fleet time of
    the first violation (NO_VIOLATION when none).
    """
    problems: list[tuple[int, str]] = []
    counts: dict[str, dict[str, int]] = {}
    publish = run.scenario.free_running.publish
    for i, ns in enumerate(run.names):
        eta, vbar = run.streams[f"/{ns}/eta"], run.streams[f"/{ns}/vbar"]
        if not np.array_equal(eta.stamps, vbar.stamps):
            odd = np.setxor1d(eta.stamps, vbar.stamps)
            problems.append((int(odd[0]), f"{ns}: eta and vbar samples are not stamped alike "
                                          f"(first at {odd[0] / NS:.6f} s)"))
            continue
        quant = StateQuantizer(run.scenario.followers[i].quantizer)
        ref_e = np.empty_like(eta.values)
        ref_v = np.empty_like(vbar.values)
        for j, (e, v) in enumerate(zip(eta.values.tolist(), vbar.values.tolist())):
            try:
                qe, qv = quant(tuple(e), tuple(v))
            except QuantizerError as exc:  # the state left every level: the run diverged here
                problems.append((int(eta.stamps[j]), f"{ns}: the run diverged at {eta.stamps[j] / NS:.6f} s "
                                                     f"(quantizer: {exc}); replayed up to there"))
                eta, vbar = Stream(eta.stamps[:j], eta.values[:j]), Stream(vbar.stamps[:j], vbar.values[:j])
                ref_e, ref_v = ref_e[:j], ref_v[:j]
                break
            ref_e[j], ref_v[j] = qe, qv
        c: dict[str, int] = {"samples": len(eta.stamps)}
        for leaf, ref in (("q_eta", ref_e), ("q_vbar", ref_v)):
            topic = f"/{ns}/{leaf}"
            pub = run.streams[topic]
            if len(eta.stamps) < len(run.streams[f"/{ns}/eta"].stamps):  # diverged: up to there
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
            # a change: the first sample, or a value unlike the previous sample's (as the node compares)
            changed = np.ones(len(ref), dtype=bool)
            changed[1:] = (ref[1:] != ref[:-1]).any(axis=1)
            must = np.flatnonzero(changed) if publish == "on_change" else np.arange(len(ref))
            missing = eta.stamps[must][~np.isin(eta.stamps[must], pub.stamps)]
            if len(missing):
                problems.append((int(missing[0]), f"{topic}: the change at {missing[0] / NS:.6f} s is not in the "
                                                  f"bag ({len(missing)} such)"))
            repeats = np.zeros(len(pub.stamps), dtype=bool)
            repeats[1:] = (pub.values[1:] == pub.values[:-1]).all(axis=1)
            c[f"{leaf}_messages"] = len(pub.stamps)
            c[f"{leaf}_changes"] = int(changed.sum())
            c[f"{leaf}_heartbeats"] = int(repeats.sum())
        counts[ns] = c
    problems.sort()
    return InvariantResult(
        "(b) quantizer replay (free-running)", not problems,
        "every published q is the quantizer's value at its sample, with memory, and every change was published"
        if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
    ), counts, problems[0][0] if problems else NO_VIOLATION


def check_controllers(run: FreeRun) -> tuple[InvariantResult, int, int]:
    """(d) every controller output recomputed from exactly the inputs it held, bit for bit.

    Returns the result, the ticks checked and the fleet time of the first violation.
    """
    from fleet_core.controller import ZERO3

    problems: list[tuple[int, str]] = []
    checked = 0
    for i, ns in enumerate(run.names):
        ct = run.controllers[ns]
        law = run.scenario.law(i)
        nin = len(ct.topics)
        J = len(ct.ticks)
        held: list[list[tuple[float, float, float]]] = []
        for c, topic in enumerate(ct.topics):
            stream = run.streams[topic]
            s = ct.inputs[:, c]
            idx, found = stream.lookup(s)
            absent = ~found & (s >= 0)
            if absent.any():
                j = int(np.flatnonzero(absent)[0])
                problems.append((int(ct.ticks[j]), f"/{ns}/controller tick {ct.ticks[j] / NS:.6f} s used {topic} "
                                                   f"stamped {s[j]} ns, which is not in the bag"))
                J = min(J, j)
            vals = stream.values[idx] if len(stream.stamps) else np.zeros((len(s), 3))
            vals[s < 0] = 0.0
            held.append([tuple(r) for r in vals.tolist()])  # type: ignore[misc]
        # the outputs recorded (without publish_derived: alpha, alpha_dot and tau; e1, e2, thetahat are derived)
        outs = {leaf: run.streams[f"/{ns}/{leaf}"] for leaf in ("alpha", "alpha_dot", "e1", "e2", "thetahat", "tau")
                if f"/{ns}/{leaf}" in run.streams}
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
        for j in range(J):
            t = int(ct.ticks[j])
            if prev_t is not None:
                thetahat = thetahat + ns_to_seconds(t - prev_t) * prev_dot
            qe, qv = held[0][j], held[1][j]
            nq = [(held[2 + 4 * m][j], held[3 + 4 * m][j]) for m in range(n_nb)]
            nal = [(held[4 + 4 * m][j], held[5 + 4 * m][j]) for m in range(n_nb)]
            p0, p0d = (held[-2][j], held[-1][j]) if law.b > 0 else (ZERO3, ZERO3)
            e1, e1d = law.tracking_errors(qe, qv, nq, p0, p0d)
            alpha, alpha_dot = law.virtual_control(e1, e1d, nal)
            out = law.control(qe, qv, e1, alpha, alpha_dot, thetahat)
            want = {"alpha": alpha, "alpha_dot": alpha_dot, "e1": e1, "e2": out.e2,
                    "thetahat": (thetahat, out.thetahat_dot, out.kappa), "tau": out.tau}
            bad = [leaf for leaf, value in want.items() if leaf in rec
                   if np.array(value, dtype=np.float64).view(np.uint64).tolist()
                   != np.array(rec[leaf][j], dtype=np.float64).view(np.uint64).tolist()]
            if bad:
                problems.append((t, f"/{ns}/{bad[0]} at {t / NS:.6f} s: recorded {rec[bad[0]][j]}, recomputed "
                                    f"{list(want[bad[0]])}"))
                break
            prev_t, prev_dot = t, out.thetahat_dot
            checked += 1
    problems.sort()
    return InvariantResult(
        "(d) control law from the inputs held (free-running)", not problems,
        f"{checked} controller ticks recomputed bit for bit ("
        + ("tau, alpha, alpha_dot, e1, e2, thetahat, kappa)" if run.scenario.publish_derived else
           "tau, alpha, alpha_dot; e1, e2, thetahat not published, thetahat stepped over the ticks' times)")
        if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
    ), checked, problems[0][0] if problems else NO_VIOLATION


def truncated_at(run: FreeRun, t_ns: int) -> FreeRun:
    """The run before fleet time ``t_ns``: every stream and every controller tick."""
    streams = {k: Stream(v.stamps[v.stamps < t_ns], v.values[v.stamps < t_ns]) for k, v in run.streams.items()}
    ctrls = {k: ControllerTicks(c.topics, c.ticks[c.ticks < t_ns], c.inputs[c.ticks < t_ns],
                                int(c.stale_ticks)) for k, c in run.controllers.items()}
    return replace(run, streams=streams, controllers=ctrls, stop_ns=min(run.stop_ns, t_ns), notes=list(run.notes))


def check_invariants(run: FreeRun) -> tuple[list[InvariantResult], dict[str, dict[str, int]], FreeRun]:
    """(b) and (d); on a bag whose recorder reported lost samples, checked up to the first discrepancy.

    A recorder starved of CPU loses samples of a depth-1 topic (and of any
    topic when it stalls longer than the history): DDS reports them lost, the
    recorder writes the counts into the bag. Then a discrepancy can be a
    recording gap as well as a fault, so both invariants are evaluated on the
    part of the run before the first one, and the report says where it ends.
    Without reported losses every discrepancy fails.
    """
    inv_b, counts, tb = check_quantizers(run)
    inv_d, _, td = check_controllers(run)
    first = min(tb, td)
    if not run.lost or first == NO_VIOLATION:
        return [inv_b, inv_d], counts, run
    worst = sorted(run.lost.items(), key=lambda kv: -kv[1])
    lost = (f"{sum(run.lost.values())} on {len(run.lost)} topic(s), most on "
            + ", ".join(f"{t} {n}" for t, n in worst[:3]))
    cut = truncated_at(run, first)
    inv_b2, _, tb2 = check_quantizers(cut)
    inv_d2, _, td2 = check_controllers(cut)
    note = (f"incomplete recording: the recorder reports samples lost ({lost}); the first discrepancy, at "
            f"{first / NS:.6f} s, may be one of them, so the invariants are checked up to it")
    for res in (inv_b2, inv_d2):
        res.reason = f"{res.reason} [checked up to {first / NS:.3f} s of {run.stop_ns / NS:.3f} s: incomplete recording]"
    run.notes.append(note)
    run.checked_until_ns = first
    return [inv_b2, inv_d2], counts, run

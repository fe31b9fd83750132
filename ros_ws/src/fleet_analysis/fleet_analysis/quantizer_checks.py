"""Invariants (a) and (b) of a lockstep recording: what the quantizers published.

(a) ``output_set``: every recorded q(eta), q(vbar) component lies in its
    quantizer's output set (Remark 2, eq. 44);
(b) ``quantizer_replay``: the recorded q sequence equals a fresh
    :class:`~fleet_core.quantizers.StateQuantizer` (with its memory) applied to
    the recorded raw eta / vbar sequence, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fleet_core.quantizers import COMPONENTS, StateQuantizer
from fleet_core.scenario import Scenario

from .invariants import MAX_VIOLATIONS, InvariantResult, bits_differ, fmt

ETA_COMPONENTS = COMPONENTS[:3]
VBAR_COMPONENTS = COMPONENTS[3:]


def check_output_set(scenario: Scenario, q_eta: NDArray[np.float64], q_vbar: NDArray[np.float64]) -> InvariantResult:
    """(a) Every recorded quantized component is a value its quantizer can output.

    Quantized signals take few distinct values, so each distinct value is tested once.
    """
    K = q_eta.shape[0]
    bad: list[str] = []
    n_bad = 0
    distinct = 0
    for i, f in enumerate(scenario.followers):
        for c in range(6):
            spec = f.quantizer[c]
            quant = spec.build()
            col = (q_eta if c < 3 else q_vbar)[:, i, c % 3]
            values, first = np.unique(col, return_index=True)
            distinct += len(values)
            for v, k in zip(values.tolist(), first.tolist()):
                if not quant.in_output_set(v):
                    count = int(np.count_nonzero(col == v))
                    n_bad += count
                    if len(bad) < MAX_VIOLATIONS:
                        topic = "q_eta" if c < 3 else "q_vbar"
                        bad.append(f"{f.name} {topic} {COMPONENTS[c]} = {fmt(v)} (first at step {k}, "
                                   f"{count} sample(s)) is not an output of the {spec.kind} quantizer")
    details = {"samples": int(K * len(scenario.followers) * 6), "distinct_values": distinct, "violating_samples": n_bad}
    if n_bad:
        return InvariantResult("output_set", False, f"{n_bad} quantized sample(s) outside the output set", bad, details)
    return InvariantResult("output_set", True,
                           f"all {details['samples']} quantized samples are quantizer outputs "
                           f"({distinct} distinct values over the followers' components)", [], details)


def replay_quantizer(scenario: Scenario, eta: NDArray[np.float64], vbar: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """q(eta), q(vbar) of every follower from fresh quantizers, sample by sample: (K, N, 3) each.

    The six component quantizers of a :class:`StateQuantizer` are independent
    (each with its own memory), so each runs over its whole column at once.
    """
    K, N = eta.shape[:2]
    qe = np.empty((K, N, 3))
    qv = np.empty((K, N, 3))
    for i, f in enumerate(scenario.followers):
        parts = StateQuantizer(f.quantizer).parts
        for c in range(6):
            src, dst = (eta, qe) if c < 3 else (vbar, qv)
            dst[:, i, c % 3] = np.fromiter(map(parts[c], src[:, i, c % 3].tolist()), dtype=np.float64, count=K)
    return qe, qv


def check_quantizer_replay(scenario: Scenario, eta: NDArray[np.float64], vbar: NDArray[np.float64],
                           q_eta: NDArray[np.float64], q_vbar: NDArray[np.float64]) -> InvariantResult:
    """(b) The recorded q sequence is the quantizer with memory applied to the recorded raw states."""
    ref_e, ref_v = replay_quantizer(scenario, eta, vbar)
    names = [f.name for f in scenario.followers]
    viol: list[str] = []
    total = 0
    first: tuple[int, str] | None = None
    for topic, rec, ref, comps in (("q_eta", q_eta, ref_e, ETA_COMPONENTS), ("q_vbar", q_vbar, ref_v, VBAR_COMPONENTS)):
        diff = bits_differ(rec, ref)
        total += int(diff.sum())
        for k, i, c in np.argwhere(diff)[:MAX_VIOLATIONS].tolist():
            if first is None or k < first[0]:
                first = (k, f"{names[i]} {topic}")
            if len(viol) < MAX_VIOLATIONS:
                viol.append(f"step {k}: {names[i]} {topic} {comps[c]} recorded {fmt(rec[k, i, c])}, "
                            f"quantizer gives {fmt(ref[k, i, c])} (from {comps[c].split('.')[0]} = "
                            f"{fmt((eta if topic == 'q_eta' else vbar)[k, i, c])})")
    details = {"samples": int(q_eta.size + q_vbar.size), "mismatches": total}
    if total:
        assert first is not None
        return InvariantResult("quantizer_replay", False,
                               f"{total} quantized sample(s) differ from the replayed quantizer, the first at "
                               f"step {first[0]} ({first[1]})", viol, details)
    return InvariantResult("quantizer_replay", True,
                           f"all {details['samples']} quantized samples equal the replay bit for bit "
                           f"({q_eta.shape[0]} steps, memory from a fresh quantizer)", [], details)

"""The hosts' clocks as the bag holds them (``/fleet/clock/<host>``, fleet_ros.time_sync): each host's measured
offset to the shore's clock, its uncertainty and drift, whether the run corrected for it, and the clock check.

A host whose offset the run did not correct (``run --no-clock-correction``),
or whose offset was known only to more than the bound (a quarter of the
control period), stamps its messages off the shore's fleet time: every input
age and every zero-order hold that spans two hosts is off by the difference.
:func:`clock_invariant` fails then, naming the host and the offset; it also
counts the inputs a controller used more than the bound before their stamp
(a negative age: a disagreement of clocks that no estimate is needed to see).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_core.clock_sync import ESTIMATE_TOPIC_PREFIX, ClockShift, ClockSyncError, estimate_of_values

from .invariants import InvariantResult

CLOCK_CHECK = "clocks"


@dataclass(frozen=True)
class HostClockRecord:
    """Every estimate one host's client published, in order (offsets and uncertainties in ms)."""

    host: str
    stamps_s: NDArray[np.float64]
    offset_ms: NDArray[np.float64]
    uncertainty_ms: NDArray[np.float64]
    drift_ppm: NDArray[np.float64]
    corrected: bool
    values: dict[str, str]
    #: host time [ns] each estimate holds at
    t_ref: NDArray[np.int64]
    #: emulated hosts (one machine): the clock error the run injected (else None: real machines, unknown)
    injected: ClockShift | None = None

    def errors_ms(self) -> NDArray[np.float64] | None:
        """Each estimate minus the injected offset at the time it holds (None: unknown truth)."""
        if self.injected is None:
            return None
        sh = self.injected
        true_at = sh.offset_ns + sh.drift_ppm * 1e-6 * (self.t_ref - sh.offset_ns - sh.t_ref)
        return self.offset_ms - true_at / 1e6

    def summary(self) -> dict[str, Any]:
        """The JSON entry of the host: the last estimate, the range over the run, the exchange counts."""
        v = self.values
        out: dict[str, Any] = {
            "offset_ms": float(self.offset_ms[-1]), "uncertainty_ms": float(self.uncertainty_ms[-1]),
            "drift_ppm": float(self.drift_ppm[-1]), "corrected": self.corrected, "estimates": int(self.offset_ms.size),
            "offset_ms_range": [float(self.offset_ms.min()), float(self.offset_ms.max())],
            "uncertainty_ms_max": float(self.uncertainty_ms.max()),
        }
        for key in ("exchanges", "answers", "bytes_out", "bytes_in"):
            if key in v:
                out[key] = int(v[key])
        err = self.errors_ms()
        if err is not None:
            running = err[self.stamps_s > 0]
            out["injected_offset_ms"] = self.injected.offset_ns / 1e6 if self.injected else 0.0
            out["injected_drift_ppm"] = self.injected.drift_ppm if self.injected else 0.0
            out["error_ms"] = float(err[-1])
            # over the estimates made while the fleet ran (the start waited for the first good one)
            out["error_ms_max_running"] = float(np.abs(running).max()) if running.size else None
        return out

    def line(self) -> str:
        err = self.errors_ms()
        truth = "" if err is None else f"; {err[-1]:+.3f} ms from the injected offset"
        return (f"  {self.host:12s} offset {self.offset_ms[-1]:+9.3f} ms +- {self.uncertainty_ms[-1]:.3f} ms, drift "
                f"{self.drift_ppm[-1]:+7.1f} ppm ({self.offset_ms.size} estimates, offset "
                f"{self.offset_ms.min():+.3f}..{self.offset_ms.max():+.3f} ms over the run)"
                + truth + ("" if self.corrected else ", NOT corrected"))


def _injected(metadata: Mapping[str, str]) -> dict[str, ClockShift]:
    out = {}
    for item in metadata.get("clock_emulated", "").split(";"):
        host, eq, text = item.strip().partition("=")
        if eq:
            try:
                out[host] = ClockShift.decode(text)
            except ClockSyncError:
                continue
    return out


def host_clocks(bag: Any) -> list[HostClockRecord]:
    """Every host's recorded clock estimates ([] when the run measured none: one machine, or lockstep)."""
    out = []
    injected = _injected(bag.metadata)
    for topic in sorted(t for t in bag.topics if t.startswith(ESTIMATE_TOPIC_PREFIX)):
        rows: list[tuple[float, float, float, float]] = []
        refs: list[int] = []
        corrected, last, host = True, {}, topic[len(ESTIMATE_TOPIC_PREFIX):]
        for _, _, msg in bag.messages([topic]):
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                try:
                    est = estimate_of_values(values)
                except ClockSyncError:
                    continue
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                rows.append((stamp, est.offset_ns / 1e6, est.uncertainty_ns / 1e6, est.drift_ppm))
                refs.append(est.t_ref)
                corrected = values.get("corrected", "true") == "true"
                last = values
        if rows:
            a = np.array(rows, dtype=np.float64)
            out.append(HostClockRecord(host, a[:, 0], a[:, 1], a[:, 2], a[:, 3], corrected, last,
                                       np.array(refs, dtype=np.int64), injected.get(host)))
    return out


def clock_lines(records: list[HostClockRecord]) -> list[str]:
    """The text output's section (none without records)."""
    if not records:
        return []
    return ["", "host clocks (offset to the shore's, measured in-band; the last estimate):",
            *(r.line() for r in records)]


def clocks_dict(records: list[HostClockRecord]) -> dict[str, dict[str, Any]]:
    """host -> its clock summary (JSON output)."""
    return {r.host: r.summary() for r in records}


def clock_invariant(records: list[HostClockRecord], bound_ms: float,
                    message_ages: Mapping[str, NDArray[np.int64]]) -> InvariantResult | None:
    """Every host's stamps in the shore's fleet time, within ``bound_ms`` (None: nothing to check)."""
    # an age below -bound: the input was used more than the bound before it was stamped (small negatives
    # within the hosts' uncertainty are what a corrected clock leaves)
    early = -bound_ms * 1e6
    negative = {kind: ages[ages < early] for kind, ages in message_ages.items() if np.any(ages < early)}
    if not records and not negative:
        return None
    violations = []
    for r in records:
        if not r.corrected and np.max(np.abs(r.offset_ms)) > bound_ms:
            worst = r.offset_ms[np.argmax(np.abs(r.offset_ms))]
            violations.append(f"host {r.host}: its clock is {worst:+.3f} ms off the shore's and the run did not "
                              f"correct it: its stamps, the input ages and holds across its link are off by that much")
        elif r.corrected and r.uncertainty_ms[-1] > bound_ms:
            violations.append(f"host {r.host}: offset known only to +-{r.uncertainty_ms[-1]:.3f} ms at the end "
                              f"(bound {bound_ms:g} ms)")
    for kind, ages in negative.items():
        violations.append(f"{ages.size} {kind} inputs used more than {bound_ms:g} ms before their stamp (age down to "
                          f"{ages.min() / 1e6:.3f} ms): the clocks of their hosts disagree")
    details = {"bound_ms": bound_ms, "hosts": len(records)}
    if violations:
        return InvariantResult(CLOCK_CHECK, False, f"the hosts' clocks disagree beyond {bound_ms:g} ms",
                               violations[:10], details)
    worst = max((float(r.uncertainty_ms[-1]) for r in records), default=0.0)
    corrected = sum(r.corrected for r in records)
    return InvariantResult(CLOCK_CHECK, True, f"{len(records)} hosts' clocks measured and {corrected} corrected, each "
                           f"known within {bound_ms:g} ms (the worst to +-{worst:.3f} ms at the end); no input "
                           f"used more than {bound_ms:g} ms before its stamp", [], details)

"""A host's clock offset to the shore's, from NTP's four timestamps: the pure estimator.

One *exchange* (RFC 5905, section 8): the host sends a request at t1 (its
clock), the shore receives it at t2 and answers at t3 (the shore's clock),
the host receives the answer at t4 (its clock). Then

* the round trip ``delay = (t4 - t1) - (t3 - t2)`` (the time on the wire,
  both ways), and
* the host's offset to the shore ``offset = ((t1 - t2) + (t4 - t3)) / 2``
  (host clock minus shore clock; NTP's theta with the opposite sign),

exact when both directions take equally long; whatever the asymmetry, the true
offset lies within ``delay / 2`` of it: the sample's **uncertainty**.

Samples that waited in a queue (a busy link, a rate limit) have a long round
trip and an asymmetric one. Each sample says only that the true offset lies
within ``delay / 2`` of its offset; the estimator takes the line
``offset(t) = offset + drift (t - t_ref)`` that stays deepest inside all those
intervals of the last ``window_ns`` (:func:`max_margin_line`, a small linear
programme), so only the exchanges with the shortest trips shape it (the
minimum-round-trip filter of NTP, extended to a slope): the **drift**. Until
the samples span ``min_fit_span_ns`` in at least ``min_fit_bins`` trains
(bins: exchanges sent close together), the drift is taken as 0 and the
offset is the middle of the tightest bounds (for the best sample, its own
offset). The estimate extrapolates the drift between exchanges.

This measures clocks; it does not set them: chrony or PTP should set the
hosts' system clocks, and the estimate then tells whether they did.

Pure NumPy, no ROS: fleet_ros.time_sync runs the exchange, fleet_analysis
reads the estimates back from the bag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import FleetError

#: Defaults of the estimator (ClockSyncSettings).
GAP_S = 1.0
BIN_S = 2.0
WINDOW_S = 120.0
MIN_FIT_BINS = 3
MIN_FIT_SPAN_S = 4.0


class ClockSyncError(FleetError, ValueError):
    """Invalid timestamps or estimator settings."""


def offset_delay(t1: int, t2: int, t3: int, t4: int) -> tuple[float, int]:
    """(offset [ns], round trip [ns]) of one exchange: host minus shore, and time on the wire both ways.

    Raises:
        ClockSyncError: the host's or the shore's times run backwards (t4 < t1 or t3 < t2).
    """
    if t4 < t1 or t3 < t2:
        raise ClockSyncError(f"timestamps out of order: t1={t1}, t2={t2}, t3={t3}, t4={t4}")
    return ((t1 - t2) + (t4 - t3)) / 2.0, (t4 - t1) - (t3 - t2)


@dataclass(frozen=True)
class ClockEstimate:
    """The estimated offset of a host's clock to the shore's, valid around host time ``t_ref``.

    ``offset_ns`` is host minus shore at ``t_ref`` (host clock), ``drift_ppm``
    its slope (ppm = ns per ms), ``uncertainty_ns`` half the round trip of the
    best sample the estimate rests on (the bound on its error from asymmetric
    paths), ``samples`` the exchanges in the window, ``rtt_ns`` that best round trip.
    """

    offset_ns: float
    uncertainty_ns: float
    drift_ppm: float
    t_ref: int
    samples: int
    rtt_ns: int

    def offset_at(self, host_ns: int) -> float:
        """The offset [ns] at host time ``host_ns`` (the drift extrapolated)."""
        return self.offset_ns + self.drift_ppm * 1e-6 * (host_ns - self.t_ref)

    def to_shore(self, host_ns: int) -> int:
        """Host time -> the shore's time (the correction a node applies to every reading of its clock)."""
        return host_ns - round(self.offset_at(host_ns))


@dataclass(frozen=True)
class ClockSyncSettings:
    """How the estimator filters and fits (see the module docstring)."""

    #: a pause longer than this between two exchanges starts a new bin (a train of requests is one bin)
    gap_ns: int = round(GAP_S * 1e9)
    #: and no bin is longer than this
    bin_ns: int = round(BIN_S * 1e9)
    window_ns: int = round(WINDOW_S * 1e9)
    min_fit_bins: int = MIN_FIT_BINS
    min_fit_span_ns: int = round(MIN_FIT_SPAN_S * 1e9)

    def __post_init__(self) -> None:
        if self.gap_ns <= 0 or self.bin_ns <= 0 or self.window_ns < self.bin_ns:
            raise ClockSyncError(f"need 0 < gap_ns, 0 < bin_ns <= window_ns, got gap_ns={self.gap_ns}, "
                                 f"bin_ns={self.bin_ns}, window_ns={self.window_ns}")
        if self.min_fit_bins < 2:
            raise ClockSyncError(f"min_fit_bins must be >= 2 (a line needs two points), got {self.min_fit_bins}")


def bins_of(t4: np.ndarray, settings: ClockSyncSettings) -> np.ndarray:
    """The bin of each exchange (``t4`` sorted): a new one after a pause of ``gap_ns`` or ``bin_ns`` into a bin."""
    out = np.zeros(t4.size, dtype=np.int64)
    current, began = 0, int(t4[0]) if t4.size else 0
    for i in range(1, t4.size):
        if t4[i] - t4[i - 1] > settings.gap_ns or t4[i] - began > settings.bin_ns:
            current, began = current + 1, int(t4[i])
        out[i] = current
    return out


def estimate(t4: np.ndarray, offsets: np.ndarray, delays: np.ndarray,
             settings: ClockSyncSettings = ClockSyncSettings()) -> ClockEstimate | None:
    """The estimate from exchanges received at host times ``t4`` with their offsets and round trips (None: none).

    Only the samples within ``window_ns`` of the newest are used. Each sample
    bounds the offset: it lies in ``[offset - delay/2, offset + delay/2]``
    (whatever the asymmetry). The estimate is the line through the middle of
    the tightest of these bounds (:func:`max_margin_line`); before the samples
    span ``min_fit_bins`` bins and ``min_fit_span_ns``, a constant (drift 0):
    the middle of the tightest lower and upper bound, which for one sample is
    its offset and in general is the minimum-round-trip filter.
    """
    t4 = np.asarray(t4, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.float64)
    delays = np.asarray(delays, dtype=np.int64)
    if not (t4.shape == offsets.shape == delays.shape) or t4.ndim != 1:
        raise ClockSyncError(f"t4, offsets, delays: expected three 1-D arrays of one length, got shapes "
                             f"{t4.shape}, {offsets.shape}, {delays.shape}")
    if t4.size == 0:
        return None
    newest = int(t4.max())
    keep = t4 >= newest - settings.window_ns
    order = np.argsort(t4[keep], kind="stable")
    t4, offsets, delays = t4[keep][order], offsets[keep][order], delays[keep][order]
    rtt = int(delays.min())
    lo = offsets - delays / 2.0
    hi = offsets + delays / 2.0
    n = int(t4.size)
    constant = float((lo.max() + hi.min()) / 2.0)
    span = int(t4[-1] - t4[0])
    if span < settings.min_fit_span_ns or int(bins_of(t4, settings)[-1]) + 1 < settings.min_fit_bins:
        return ClockEstimate(constant, rtt / 2.0, 0.0, newest, n, rtt)
    fitted = max_margin_line((t4 - newest) / 1e9, lo - constant, hi - constant)
    if fitted is None:
        return ClockEstimate(constant, rtt / 2.0, 0.0, newest, n, rtt)
    intercept, slope = fitted
    return ClockEstimate(constant + intercept, rtt / 2.0, slope * 1e-3, newest, n, rtt)


def max_margin_line(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float] | None:
    """The line ``a + b x`` that keeps the widest margin m inside every ``[lo_i, hi_i]`` (a linear programme).

    Maximises m subject to ``lo_i + m <= a + b x_i <= hi_i - m``: a sample that
    waited in a queue has a wide interval and does not bind, so only the
    exchanges with the shortest trips in each direction shape the line (the
    lower envelope of one-way delays, Moon, Skelly and Towsley's skew
    estimate), and m is then the shortest one-way trip. None when the
    programme has no solution (fewer than two distinct times).
    """
    from scipy.optimize import linprog

    n = x.size
    ones = np.ones(n)
    a_ub = np.vstack([np.column_stack([-ones, -x, ones]), np.column_stack([ones, x, ones])])
    b_ub = np.concatenate([-lo, hi])
    res = linprog(np.array([0.0, 0.0, -1.0]), A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 3, method="highs")
    if res.status != 0 or not np.all(np.isfinite(res.x)):
        return None
    return float(res.x[0]), float(res.x[1])


class ClockOffsetEstimator:
    """Collects exchanges (t1..t4) and keeps the current :class:`ClockEstimate` (see :func:`estimate`)."""

    def __init__(self, settings: ClockSyncSettings = ClockSyncSettings(), capacity: int = 256) -> None:
        self.settings = settings
        self._t4 = np.zeros(capacity, dtype=np.int64)
        self._offset = np.zeros(capacity, dtype=np.float64)
        self._delay = np.zeros(capacity, dtype=np.int64)
        self._n = 0
        self.current: ClockEstimate | None = None

    @property
    def count(self) -> int:
        """Exchanges held (at most the capacity; the oldest go first)."""
        return min(self._n, self._t4.size)

    def add(self, t1: int, t2: int, t3: int, t4: int) -> ClockEstimate | None:
        """Add one exchange and return the new estimate (an exchange out of order is refused: ClockSyncError)."""
        offset, delay = offset_delay(t1, t2, t3, t4)
        i = self._n % self._t4.size
        self._t4[i], self._offset[i], self._delay[i] = t4, offset, delay
        self._n += 1
        n = self.count
        self.current = estimate(self._t4[:n], self._offset[:n], self._delay[:n], self.settings)
        return self.current


@dataclass(frozen=True)
class ClockShift:
    """An emulated clock error (the ``clock`` fault): reads ``true + offset + drift (true - t_ref)``."""

    offset_ns: int = 0
    drift_ppm: float = 0.0
    t_ref: int = 0

    def apply(self, true_ns: int) -> int:
        return true_ns + self.offset_ns + round(self.drift_ppm * 1e-6 * (true_ns - self.t_ref))

    def encode(self) -> str:
        """As one string (an environment variable's value): ``offset_ns,drift_ppm,t_ref``."""
        return f"{self.offset_ns},{self.drift_ppm!r},{self.t_ref}"

    @classmethod
    def decode(cls, text: str) -> ClockShift:
        parts = text.split(",")
        try:
            if len(parts) != 3:
                raise ValueError(text)
            shift = cls(int(parts[0]), float(parts[1]), int(parts[2]))
        except ValueError:
            raise ClockSyncError(f"clock shift {text!r}: expected offset_ns,drift_ppm,t_ref") from None
        if not math.isfinite(shift.drift_ppm):
            raise ClockSyncError(f"clock shift {text!r}: drift must be finite")
        return shift


#: The group of host settings (fleet_core.faults.HostSettings) an emulated clock fault gives its host, with its
#: keys: fleet_bringup.clock_setup reads them.
CLOCK_SETTINGS = "clock"
CLOCK_OFFSET_MS = "offset_ms"
CLOCK_DRIFT_PPM = "drift_ppm"
#: ... and hands them to every process of the host in its environment (the process's time source,
#: fleet_ros.time_source, shifts its clock by them).
CLOCK_OFFSET_ENV = "FLEET_CLOCK_OFFSET_MS"
CLOCK_DRIFT_ENV = "FLEET_CLOCK_DRIFT_PPM"

#: Where each host's estimate is published and recorded (``/fleet/clock/<host>``, diagnostic_msgs/DiagnosticArray,
#: one status named by the host with the ESTIMATE_KEYS as values): fleet_ros.time_sync writes it,
#: fleet_analysis reads it back from the bag.
ESTIMATE_TOPIC_PREFIX = "/fleet/clock/"
#: The exchange's topics of a host: ``/fleet/time_sync/<host>/request`` and ``.../response``.
SYNC_TOPIC_PREFIX = "/fleet/time_sync/"
ESTIMATE_KEYS = ("offset_ns", "uncertainty_ns", "drift_ppm", "t_ref", "samples", "rtt_ns", "corrected",
                 "exchanges", "answers", "bytes_out", "bytes_in")


def estimate_values(est: ClockEstimate, *, corrected: bool, exchanges: int, answers: int, bytes_out: int,
                    bytes_in: int) -> dict[str, str]:
    """An estimate and its exchange counts as the key/value strings of its status (ESTIMATE_KEYS)."""
    return {"offset_ns": f"{est.offset_ns:.0f}", "uncertainty_ns": f"{est.uncertainty_ns:.0f}",
            "drift_ppm": f"{est.drift_ppm:.3f}", "t_ref": str(est.t_ref), "samples": str(est.samples),
            "rtt_ns": str(est.rtt_ns), "corrected": "true" if corrected else "false", "exchanges": str(exchanges),
            "answers": str(answers), "bytes_out": str(bytes_out), "bytes_in": str(bytes_in)}


def estimate_of_values(values: dict[str, str]) -> ClockEstimate:
    """The estimate of a status's key/value strings (ClockSyncError naming a missing or bad key)."""
    try:
        return ClockEstimate(float(values["offset_ns"]), float(values["uncertainty_ns"]),
                             float(values["drift_ppm"]), int(values["t_ref"]), int(values["samples"]),
                             int(values["rtt_ns"]))
    except KeyError as exc:
        raise ClockSyncError(f"clock estimate: no value {exc.args[0]!r}") from None
    except ValueError as exc:
        raise ClockSyncError(f"clock estimate: {exc}") from None

"""QoS profiles of the fleet, chosen explicitly and passed in by every node.

``STEP_QOS`` carries the lockstep data: reliable so nothing is lost,
transient-local with a bounded history so a subscriber that matches a moment
after the first sample (DDS discovery is asynchronous) still receives it. The
history depth bounds how far the recorder may lag (the lockstep node holds
the run back to ``recorder_window`` steps, well inside the depth).
``CLOCK_QOS`` is the ROS convention for ``/clock``: best effort, depth 1.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .topics import STEP_DEPTH, SWEEP_DEPTH


def _profile(durability: DurabilityPolicy, depth: int | None, *,
             reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE) -> QoSProfile:
    """A profile of the fleet: keep_last ``depth``, or keep_all when depth is None."""
    if depth is None:
        return QoSProfile(reliability=reliability, durability=durability, history=HistoryPolicy.KEEP_ALL)
    return QoSProfile(reliability=reliability, durability=durability, history=HistoryPolicy.KEEP_LAST, depth=depth)


_LATCH = DurabilityPolicy.TRANSIENT_LOCAL
_VOLATILE = DurabilityPolicy.VOLATILE

STEP_QOS = _profile(_LATCH, STEP_DEPTH)

#: The neighbour-iteration topics: as STEP_QOS with room for the sweeps.
SWEEP_QOS = _profile(_LATCH, SWEEP_DEPTH)

#: Every subscription of the fleet's nodes: reliable, transient-local and
#: keep_all on the reader side, so a burst (a bag played without flow
#: control, a recorder that lags) is queued, never overwritten; the writers'
#: bounded histories still bound what a late subscriber is resent.
INPUT_QOS = _profile(_LATCH, None)
RECORD_QOS = INPUT_QOS

CLOCK_QOS = _profile(_VOLATILE, 1, reliability=ReliabilityPolicy.BEST_EFFORT)

#: The live view's subscriptions (fleet_runtime.live_view): best effort and volatile, so a viewer never holds a
#: publisher back (it takes what it can); a history to ride out a burst between two of its callbacks.
LIVE_QOS = _profile(_VOLATILE, 100, reliability=ReliabilityPolicy.BEST_EFFORT)

#: Visualisation topics: reliable, latched last value, small history.
VIS_QOS = _profile(_LATCH, 10)

#: Free-running mode, quantized states published on change: the current value,
#: latched (a late subscriber gets it at once), nothing older.
LATCHED_QOS = _profile(_LATCH, 1)

#: Free-running mode, every other stream (states, outputs, leader): reliable,
#: transient-local, a short history; consumers keep only the newest value.
FREE_QOS = _profile(_LATCH, 100)

#: Free-running mode under a policy with ``reliability: best_effort`` (fleet_core.communication): the writers of the
#: event-triggered topics (q_eta, q_vbar, alpha, alpha_dot, p0, p0_dot) send each message once, with no
#: acknowledgements and no repairs on the link; a lost one is replaced by the next event or heartbeat.
EVENT_BEST_EFFORT_QOS = _profile(_VOLATILE, 1, reliability=ReliabilityPolicy.BEST_EFFORT)

#: The readers of those topics (a best-effort reader matches reliable writers as well): a history to ride out
#: a burst between two callbacks.
INPUT_BEST_EFFORT_QOS = _profile(_VOLATILE, 100, reliability=ReliabilityPolicy.BEST_EFFORT)


def event_qos(reliability: str, reliable: QoSProfile) -> tuple[QoSProfile, QoSProfile]:
    """(writer, reader) profiles of an event-triggered topic in free mode: ``reliable``'s writer profile
    and INPUT_QOS, or the best-effort pair."""
    if reliability == "best_effort":
        return EVENT_BEST_EFFORT_QOS, INPUT_BEST_EFFORT_QOS
    return reliable, INPUT_QOS


#: /diagnostics as diagnostic_updater publishes it: reliable, volatile, depth 10.
DIAGNOSTICS_QOS = _profile(_VOLATILE, 10)

#: Reading /diagnostics without losing a message: reliable, volatile (as its writers), keep_all.
DIAGNOSTICS_READ_QOS = _profile(_VOLATILE, None)

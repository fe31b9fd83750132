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

STEP_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
    depth=STEP_DEPTH,
)

#: The neighbour-iteration topics: as STEP_QOS with room for the sweeps.
SWEEP_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
    depth=SWEEP_DEPTH,
)

#: Every subscription of the fleet's nodes: reliable, transient-local and
#: keep_all on the reader side, so a burst (a bag played without flow
#: control, a recorder that lags) is queued, never overwritten; the writers'
#: bounded histories still bound what a late subscriber is resent.
INPUT_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_ALL,
)
RECORD_QOS = INPUT_QOS

CLOCK_QOS = QoSProfile(
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
)

#: Visualisation topics: reliable, latched last value, small history.
VIS_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
)

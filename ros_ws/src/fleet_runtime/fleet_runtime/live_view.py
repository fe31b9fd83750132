"""live_view: the running fleet, served to the Foxglove app over the Foxglove WebSocket protocol.

``run.py --live`` starts it (fleet_bringup.plan_live). It subscribes to the
fleet's per-step topics (each vessel's eta, q_eta and q_vbar, the leader's
p0) as serialized CDR (``raw=True``, read by fleet_ros.wire), keeps only
the newest values and counts, and every ``period`` seconds of wall time
logs them to foxglove-sdk channels served by the SDK's WebSocket server
(bound to ``host``:``port``, 127.0.0.1 by default: traffic stays on this machine):

* ``/<vessel>/pose``, ``/leader/pose``: foxglove.PoseInFrame in ``world``
  (x, y, yaw quaternion; timestamp = the stamp of the value, sim or fleet time);
* ``/tf``: foxglove.FrameTransforms world -> ``<vessel>/base_link`` and ``leader``;
* ``/fleet/scene``: foxglove.SceneUpdate, an arrow per vessel and the
  leader, and each one's path (the last ``path_length`` poses shown);
* ``/<vessel>/tracking_error``: JSON, ``error`` = |p_i - p0| (eq. 19, p0 of
  the nearest stamp) and its components ``error_x``, ``error_y``, ``error_psi``;
* ``/<vessel>/quantizer``: JSON, quantizer events (publications of q(eta)
  and q(vbar)) since the start and per second;
* ``/fleet/rates``: JSON, messages per second of every watched topic, by vessel.

Why a viewer takes what it can: the subscriptions are best effort and
volatile, so a slow viewer never holds a publisher back and never joins
the step handshake; under heavy load it may miss samples, which then
count short in the rates (the bag stays the record). It subscribes only
while a client subscribes to one of its channels (and for UNWATCHED_S after
the last one left), so unwatched it costs next to nothing; the counts of
events start with the first watch. Nothing is built for a channel no client
subscribes to (``has_sinks``).
"""

from __future__ import annotations

import json
import math
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import (ArrowPrimitive, Color, FrameTransform, FrameTransforms, LinePrimitive, Point3, Pose,
                               PoseInFrame, Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3)
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from rclpy.node import Node

from fleet_ros.host_namespace import MACHINE_NETNS_ENV, NETNS_ENV, join_namespace
from fleet_ros.node_main import main_for
from fleet_ros.node_params import ConfigError, ParamSpec, declare
from fleet_ros.qos import LIVE_QOS
from fleet_ros.stamps import WORLD_FRAME
from fleet_ros.topics import LEADER_NS, LIVE_VIEW_HOST, LIVE_VIEW_PORT, follower_topic
from fleet_ros.visualization import PATH_LENGTH, yaw_quaternion
from fleet_ros.wire import layout_wire

PARAMS = (
    ParamSpec("followers", [""], "follower namespaces to show"),
    ParamSpec("host", LIVE_VIEW_HOST, "address the WebSocket server binds (127.0.0.1: this machine only)"),
    ParamSpec("port", LIVE_VIEW_PORT, "TCP port of the WebSocket server", 1, 65535),
    ParamSpec("period", 0.05, "seconds of wall time between two updates sent to clients", 0.01, 10.0),
    ParamSpec("path_length", PATH_LENGTH, "poses kept in each path of the scene", 2, 1000000),
)

#: The foxglove channels (docs/foxglove_layout.json shows them): the fleet's, and each body's.
TF_CHANNEL = "/tf"
SCENE_CHANNEL = "/fleet/scene"
RATES_CHANNEL = "/fleet/rates"
VESSEL_CHANNELS = ("pose", "tracking_error", "quantizer")


def channel_topics(followers: list[str]) -> list[str]:
    """Every channel the live view serves for a fleet of ``followers``."""
    return [TF_CHANNEL, SCENE_CHANNEL, RATES_CHANNEL, "/leader/pose",
            *(f"/{ns}/{leaf}" for ns in followers for leaf in VESSEL_CHANNELS)]


#: The watched topics of a vessel: leaf -> message type. Only eta is read (fleet_ros.wire), and only its newest
#: message at each update; q(eta) and q(vbar) are counted. Every topic more is one callback more per step.
VESSEL_TOPICS = {"eta": Vector3Stamped, "q_eta": Vector3Stamped, "q_vbar": TwistStamped}
#: Stamps of p0 kept to find the one nearest a vessel's (lockstep: eta at t_(k+1) comes before p0 of t_(k+1)).
P0_HISTORY = 64
#: Seconds of wall time over which rates are counted.
RATE_WINDOW_S = 1.0
#: Seconds without any client subscribed after which the live view drops its subscriptions.
UNWATCHED_S = 5.0

#: Colours of the scene: the leader red, the vessels from a small palette.
LEADER_COLOR = (0.9, 0.1, 0.1)
PALETTE = ((0.12, 0.47, 0.71), (0.17, 0.63, 0.17), (1.0, 0.5, 0.05), (0.58, 0.4, 0.74), (0.55, 0.34, 0.29),
           (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))

TRACKING_ERROR_SCHEMA = {
    "type": "object",
    "properties": {"t": {"type": "number", "description": "stamp of eta [s]"},
                   "error": {"type": "number", "description": "|p_i - p0| (eq. 19)"},
                   "error_x": {"type": "number", "description": "x_i - x0 [m]"},
                   "error_y": {"type": "number", "description": "y_i - y0 [m]"},
                   "error_psi": {"type": "number", "description": "psi_i - psi0 [rad]"}},
}
QUANTIZER_SCHEMA = {
    "type": "object",
    "properties": {"t": {"type": "number"}, "q_eta_events": {"type": "integer"}, "q_vbar_events": {"type": "integer"},
                   "q_eta_per_s": {"type": "number"}, "q_vbar_per_s": {"type": "number"}},
}
RATES_SCHEMA = {"type": "object", "description": "messages per second of every watched topic, by vessel",
                "additionalProperties": {"type": "object", "additionalProperties": {"type": "number"}}}


def _stamp(ns: int) -> Timestamp:
    sec, nsec = divmod(ns, 1_000_000_000)
    return Timestamp(sec, nsec)


def _pose(eta: tuple[float, ...]) -> Pose:
    """x, y and the yaw quaternion of a pose eta = (x, y, psi), as fleet_ros.visualization has it."""
    qz, qw = yaw_quaternion(eta[2])
    return Pose(position=Vector3(x=eta[0], y=eta[1], z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=qz, w=qw))


class _Track:
    """What the view holds of one body (a vessel or the leader): newest pose, its path, its channel."""

    def __init__(self, name: str, frame: str, color: tuple[float, float, float], path_length: int) -> None:
        self.name = name
        self.frame = frame
        self.color = Color(r=color[0], g=color[1], b=color[2], a=1.0)
        self.pose_channel = PoseInFrameChannel(f"/{name}/pose")
        self.latest: tuple[int, tuple[float, ...]] | None = None
        #: a vessel's newest eta as received (serialized CDR), not decoded yet
        self.raw: bytes | None = None
        self.shown_ns: int | None = None
        self.path: deque[Point3] = deque(maxlen=path_length)


class LiveViewNode(Node):
    """Live view; see the module docstring. ``serve`` starts the WebSocket server (foxglove.start_server's
    keywords); :func:`main` passes one that starts it in the machine's network namespace."""

    def __init__(self, *, node_name: str = "live_view", namespace: str | None = None,
                 serve: Callable[..., Any] = foxglove.start_server) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.followers = [f for f in values["followers"] if f]
        if not self.followers:
            raise ConfigError(f"{self.get_fully_qualified_name()}: followers: no follower to show")
        try:
            server = serve(name="fleet", host=str(values["host"]), port=int(values["port"]))
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types for bind failures
            raise ConfigError(f"{self.get_fully_qualified_name()}: cannot serve on "
                              f"{values['host']}:{values['port']}: {exc}") from exc
        self.server = server
        self.get_logger().info(f"Foxglove WebSocket server on ws://{values['host']}:{server.port}")
        n = int(values["path_length"])
        self.leader = _Track("leader", "leader", LEADER_COLOR, n)
        self.vessels = {ns: _Track(ns, f"{ns}/base_link", PALETTE[i % len(PALETTE)], n)
                        for i, ns in enumerate(self.followers)}
        self.tf_channel = FrameTransformsChannel(TF_CHANNEL)
        self.scene_channel = SceneUpdateChannel(SCENE_CHANNEL)
        self.error_channels = {ns: foxglove.Channel(f"/{ns}/tracking_error", schema=TRACKING_ERROR_SCHEMA)
                               for ns in self.followers}
        self.quantizer_channels = {ns: foxglove.Channel(f"/{ns}/quantizer", schema=QUANTIZER_SCHEMA)
                                   for ns in self.followers}
        self.rates_channel = foxglove.Channel(RATES_CHANNEL, schema=RATES_SCHEMA)
        self.p0: deque[tuple[int, tuple[float, ...]]] = deque(maxlen=P0_HISTORY)
        #: messages received per (vessel, leaf), since the start and at the last rate count
        self.counts: dict[tuple[str, str], int] = {(ns, leaf): 0 for ns in self.followers for leaf in VESSEL_TOPICS}
        self.counted: dict[tuple[str, str], int] = dict(self.counts)
        self.rates: dict[tuple[str, str], float] = dict.fromkeys(self.counts, 0.0)
        self.rate_clock = self.get_clock().now().nanoseconds
        self.channels: list[Any] = [self.tf_channel, self.scene_channel, self.rates_channel,
                                    *(t.pose_channel for t in (self.leader, *self.vessels.values())),
                                    *self.error_channels.values(), *self.quantizer_channels.values()]
        #: the subscriptions, there only while a client watches (see watch)
        self.subs: list[Any] = []
        self.unwatched_since: int | None = None
        self.timer = self.create_timer(float(values["period"]), self.update)

    def watch(self, now: int) -> bool:
        """Subscribe while a client subscribes to any channel; unsubscribe UNWATCHED_S after the last one left.

        So ``--live`` costs next to nothing until someone watches; the counts start with the first watch."""
        watched = any(c.has_sinks() for c in self.channels)
        if watched and not self.subs:
            self.rate_clock, self.counted = now, dict(self.counts)  # rates count from here
            self.subs = [self.create_subscription(Vector3Stamped, f"{LEADER_NS}/p0", self._on_p0, LIVE_QOS,
                                                  raw=True)]
            for ns in self.followers:
                for leaf, msg_type in VESSEL_TOPICS.items():
                    self.subs.append(self.create_subscription(
                        msg_type, follower_topic(ns, leaf), self._receiver(ns, leaf), LIVE_QOS, raw=True))
        if watched or not self.subs:
            self.unwatched_since = None
        elif self.unwatched_since is None:
            self.unwatched_since = now
        elif now - self.unwatched_since >= UNWATCHED_S * 1e9:
            for sub in self.subs:
                self.destroy_subscription(sub)
            self.subs = []
        return bool(self.subs)

    # --- receiving: only the newest values and the counts ---------------------------------------

    def _on_p0(self, data: bytes) -> None:
        sample = layout_wire(Vector3Stamped).decode(data, f"{LEADER_NS}/p0")
        self.p0.append(sample)
        self.leader.latest = sample

    def _receiver(self, ns: str, leaf: str) -> Any:
        key = (ns, leaf)
        if leaf != "eta":
            def count(_data: bytes) -> None:
                self.counts[key] += 1
            return count
        track = self.vessels[ns]

        def keep(data: bytes) -> None:
            self.counts[key] += 1
            track.raw = data  # decoded at the next update, if it is still the newest

        return keep

    # --- sending: every period, what changed --------------------------------------------------

    def update(self) -> None:
        now = self.get_clock().now().nanoseconds
        if not self.watch(now):
            return
        if now - self.rate_clock >= RATE_WINDOW_S * 1e9:
            self._count_rates(now)
        for ns, track in self.vessels.items():
            if track.raw is not None:
                track.latest = layout_wire(Vector3Stamped).decode(track.raw, follower_topic(ns, "eta"))
                track.raw = None
        tracks = [self.leader, *self.vessels.values()]
        moved = [t for t in tracks if t.latest is not None and t.latest[0] != t.shown_ns]
        for track in moved:
            assert track.latest is not None
            track.shown_ns = track.latest[0]
            track.path.append(Point3(x=track.latest[1][0], y=track.latest[1][1], z=0.0))
        if not moved:
            return
        for track in moved:
            if track.pose_channel.has_sinks():
                assert track.latest is not None
                ns, eta = track.latest
                track.pose_channel.log(PoseInFrame(timestamp=_stamp(ns), frame_id=WORLD_FRAME, pose=_pose(eta)))
        if self.tf_channel.has_sinks():
            self.tf_channel.log(FrameTransforms(transforms=[self._transform(t) for t in moved]))
        if self.scene_channel.has_sinks():
            self.scene_channel.log(SceneUpdate(entities=[self._entity(t) for t in tracks if t.latest is not None]))
        for ns in self.followers:
            track = self.vessels[ns]
            if track in moved and self.error_channels[ns].has_sinks():
                self._log_error(ns, track)

    def _count_rates(self, now: int) -> None:
        dt = (now - self.rate_clock) / 1e9
        self.rate_clock = now
        for key, n in self.counts.items():
            self.rates[key] = (n - self.counted[key]) / dt
            self.counted[key] = n
        t = self.vessels[self.followers[0]].shown_ns
        t_s = (t or 0) / 1e9
        if self.rates_channel.has_sinks():
            by_vessel: dict[str, dict[str, float]] = {ns: {} for ns in self.followers}
            for (ns, leaf), rate in self.rates.items():
                by_vessel[ns][leaf] = rate
            self.rates_channel.log(json.dumps(by_vessel))
        for ns, channel in self.quantizer_channels.items():
            if channel.has_sinks():
                channel.log(json.dumps({"t": t_s, "q_eta_events": self.counts[(ns, "q_eta")],
                                        "q_vbar_events": self.counts[(ns, "q_vbar")],
                                        "q_eta_per_s": self.rates[(ns, "q_eta")],
                                        "q_vbar_per_s": self.rates[(ns, "q_vbar")]}))

    def _log_error(self, ns: str, track: _Track) -> None:
        assert track.latest is not None
        stamp, eta = track.latest
        if not self.p0:
            return
        _, p0 = min(self.p0, key=lambda s: abs(s[0] - stamp))
        msg = {"t": stamp / 1e9, "error": math.dist(eta, p0), "error_x": eta[0] - p0[0], "error_y": eta[1] - p0[1],
               "error_psi": eta[2] - p0[2]}
        self.error_channels[ns].log(json.dumps(msg))

    @staticmethod
    def _transform(track: _Track) -> FrameTransform:
        assert track.latest is not None
        ns, eta = track.latest
        qz, qw = yaw_quaternion(eta[2])
        return FrameTransform(timestamp=_stamp(ns), parent_frame_id=WORLD_FRAME, child_frame_id=track.frame,
                              translation=Vector3(x=eta[0], y=eta[1], z=0.0),
                              rotation=Quaternion(x=0.0, y=0.0, z=qz, w=qw))

    @staticmethod
    def _entity(track: _Track) -> SceneEntity:
        assert track.latest is not None
        ns, eta = track.latest
        return SceneEntity(
            timestamp=_stamp(ns), frame_id=WORLD_FRAME, id=track.name,
            arrows=[ArrowPrimitive(pose=_pose(eta), shaft_length=0.6, shaft_diameter=0.15, head_length=0.3,
                                   head_diameter=0.35, color=track.color)],
            lines=[LinePrimitive(points=list(track.path), thickness=2.0, scale_invariant=True, color=track.color)])

    def close(self) -> None:
        """Stop the server (run_nodes calls it on the way out)."""
        self.server.stop()


def main(args: list[str] | None = None) -> None:
    """The live view's process. With NETNS_ENV set (run.py --hosts) it joins that host's network
    namespace for ROS, but first starts a thread that stays in the machine's, which starts the server."""
    path = os.environ.get(NETNS_ENV)
    if not path:
        main_for(LiveViewNode)(args)
        return
    machine = os.environ.get(MACHINE_NETNS_ENV)
    if machine:  # started by a supervisor inside its own host: over to the machine's side first
        os.close(join_namespace(machine))
    machine_side = ThreadPoolExecutor(max_workers=1, thread_name_prefix="live-server")
    machine_side.submit(lambda: None).result()  # its thread exists now, in the machine's namespace
    join_namespace(path)  # this thread, and every thread it starts (rclpy, DDS), on the host

    def serve(**kwargs: Any) -> Any:
        return machine_side.submit(foxglove.start_server, **kwargs).result()

    main_for(lambda: LiveViewNode(serve=serve))(args)


if __name__ == "__main__":
    main()

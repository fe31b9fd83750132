"""Topic names, message types and who publishes and subscribes: the product's interface.

Pure Python, no rclpy import. One namespace per follower (``/<name>``, the
scenario's follower name), ``/leader`` for the leader, ``/lockstep`` for the
step handshake. ``TOPIC_TABLE`` is the single source of the README's topic
table and of the tests that compare a live graph against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from fleet_core.faults import LINKS_TOPIC as LINKS_TOPIC  # measured link faults (fleet_analysis reads it too)
from fleet_core.layouts import (ACCEL, DERIVED_LEAVES, JOINT_STATE, SAMPLE_LEAVES, TWIST, VECTOR3,  # noqa: F401
                                WRENCH, controller_inputs)  # (the one layout table)

POSE = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
ODOMETRY = "nav_msgs/msg/Odometry"
CLOCK = "rosgraph_msgs/msg/Clock"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"

LEADER_NS = "/leader"
LOCKSTEP_NS = "/lockstep"
CLOCK_TOPIC = "/clock"
TICK_TOPIC = "/lockstep/tick"
RECORDER_PROGRESS_TOPIC = "/lockstep/recorded"
#: Free-running mode: fleet time 0 (the start instant) and the fleet time at which every node stops ticking.
START_TOPIC = "/fleet/start"
STOP_TOPIC = "/fleet/stop"
#: Free-running mode: every node's matched peers per endpoint (fleet_ros.connections), and the fleet clock's
#: verdict on the run's edges with the time each took to connect (at the start, and at every reconnection).
CONNECTIONS_TOPIC = "/fleet/connections"
CONNECTED_TOPIC = "/fleet/connected"
#: Free-running mode: kills and respawns (--respawn): the supervisor's "killed", the respawned node's "resumed"
#: with the fleet time it acts from and the state it resumed from (the check verifies every tick after it).
RESTARTS_TOPIC = "/fleet/restarts"
DIAGNOSTICS_TOPIC = "/diagnostics"
FLEET_CLOCK_NODE = "fleet_clock"
INTRUDERS_TOPIC = "/monitor/intruders"

#: History depth of the per-step topics (see fleet_ros.qos). It must exceed the
#: number of messages a publisher can emit on one topic before the slowest
#: reader has taken them: recorder_window steps' worth for the recorder, and
#: a whole burst for a consumer without flow control (a replayed bag, a slow
#: ``ros2 topic echo``). A transient-local subscriber first replays up to this
#: many past samples (10 s of a run at T = 0.01 s).
STEP_DEPTH = 1000
#: History depth of the neighbour-iteration topics (alpha_sweeps - 1 messages a step).
SWEEP_DEPTH = 2000

#: SAMPLE_LEAVES (fleet_core.layouts): per-step topics that carry the samples t_0 .. t_K
#: (K + 1 messages in a run of K steps): the plant's state and its quantized value at
#: t_(k+1) are the last acts of step k, and the ones at t_0 come out before step 0.

#: Node names inside a follower namespace, and of the singletons.
PLANT_NODE = "vessel_sim"
#: A follower with an outside plant (the scenario's ``plant:``): the adapter node, and the name the run gives
#: the outside program's process (its own node names are its own).
ADAPTER_NODE = "plant_adapter"
OUTSIDE_PLANT = "plant"
QUANTIZER_NODE = "quantizer"
CONTROLLER_NODE = "controller"
LEADER_NODE = "leader"
LOCKSTEP_NODE = "lockstep"
RECORDER_NODE = "recorder"
MONITOR_NODE = "monitor"
LIVE_VIEW_NODE = "live_view"
#: The live view's Foxglove WebSocket server (run.py --live-host / --live-port): this machine only by default.
LIVE_VIEW_HOST = "127.0.0.1"
LIVE_VIEW_PORT = 8765

#: Leaves of the fleet control topics: each has exactly one publisher, which
#: the graph monitor checks (an intruder publishing tau would steer a vessel).
CONTROL_LEAVES = ("tau", "q_eta", "q_vbar", "q_eta_local", "q_vbar_local", "alpha", "alpha_dot", "alpha_sweep", "alpha_dot_sweep", "p0", "p0_dot",
                  "tick", "start", "stop", "connected")


#: The rows of DERIVED_LEAVES say so.
DERIVED_NOTE = "; not published with publish_derived false (check and report derive it)"


@dataclass(frozen=True)
class TopicInfo:
    """One row of the topic table (``{ns}`` stands for a follower namespace)."""

    name: str
    type: str
    publisher: str
    subscribers: str
    fields: str
    per_step: bool = True
    #: run modes in which the topic exists (see fleet_core.timing.RUN_MODES)
    modes: tuple[str, ...] = ("lockstep", "free")
    #: only for followers with an outside plant, and not recorded (its QoS is the outside program's)
    outside: bool = False


TOPIC_TABLE: tuple[TopicInfo, ...] = (
    TopicInfo("/{ns}/eta", VECTOR3, "vessel_sim", "quantizer, recorder, live_view",
              "raw pose eta = (x [m], y [m], psi [rad], unwrapped) in vector.x/y/z; frame world (eta, vbar, v: "
              "plant_adapter's, from /{ns}/plant/odom, for a follower with an outside plant)"),
    TopicInfo("/{ns}/vbar", TWIST, "vessel_sim", "quantizer, recorder",
              "raw Earth-frame velocity vbar = J(psi) v: twist.linear.x/y [m/s], twist.angular.z = r [rad/s]"),
    TopicInfo("/{ns}/v", TWIST, "vessel_sim", "recorder",
              "body velocity v: linear.x surge, linear.y sway [m/s], angular.z yaw rate [rad/s]; frame {ns}/base_link"
              + DERIVED_NOTE),
    TopicInfo("/{ns}/q_eta", VECTOR3, "quantizer", "own and out-neighbours' controller, recorder, live_view",
              "q(eta), same layout as eta"),
    TopicInfo("/{ns}/q_vbar", TWIST, "quantizer", "own and out-neighbours' controller, lockstep, recorder, live_view",
              "q(vbar), same layout as vbar"),
    TopicInfo("/{ns}/q_eta_local", VECTOR3, "quantizer", "own controller, recorder",
              "free-running mode under a policy with own_q current (docs/communication.md): q(eta) on board, "
              "every change and a 1 s heartbeat; q_eta then carries what the rules send to the out-neighbours",
              per_step=False, modes=("free",)),
    TopicInfo("/{ns}/q_vbar_local", TWIST, "quantizer", "own controller, recorder",
              "free-running mode under own_q current: q(vbar) on board, as q_eta_local", per_step=False,
              modes=("free",)),
    TopicInfo("/{ns}/alpha", TWIST, "controller", "out-neighbours' controllers (acyclic graphs), recorder",
              "stabilising function alpha (24), layout of vbar"),
    TopicInfo("/{ns}/alpha_dot", ACCEL, "controller", "out-neighbours' controllers (acyclic graphs), recorder",
              "alpha_dot (26): accel.linear.x/y [m/s^2], accel.angular.z [rad/s^2]"),
    TopicInfo("/{ns}/alpha_sweep", TWIST, "controller", "out-neighbours' controllers, recorder",
              "graphs with cycles only: neighbour-iteration iterates 1..S-1 of alpha, in sweep order", per_step=False,
              modes=("lockstep",)),
    TopicInfo("/{ns}/alpha_dot_sweep", ACCEL, "controller", "out-neighbours' controllers, recorder",
              "graphs with cycles only: iterates 1..S-1 of alpha_dot", per_step=False, modes=("lockstep",)),
    TopicInfo("/{ns}/tau", WRENCH, "controller", "vessel_sim or the outside plant, recorder",
              "control input tau (20): wrench.force.x surge [N], force.y sway [N], torque.z yaw [N m]; held over [t_k, t_k+T)"),
    TopicInfo("/{ns}/e1", VECTOR3, "controller", "recorder", "e1 (22), layout of eta" + DERIVED_NOTE),
    TopicInfo("/{ns}/e2", VECTOR3, "controller", "recorder", "e2 (23), layout of vbar" + DERIVED_NOTE),
    TopicInfo("/{ns}/thetahat", JOINT_STATE, "controller", "recorder",
              "name = [thetahat, thetahat_dot, kappa], position = thetahat used at t_k, thetahat_dot (21), kappa (25)"
              + DERIVED_NOTE),
    TopicInfo("/{ns}/input_stamps", DIAGNOSTICS, "controller", "recorder, check",
              "free-running mode: per tick, the stamp [ns of fleet time] of every input the controller used "
              "(status.values: key = input topic, value = stamp; level WARN and message naming stale inputs); "
              "header.stamp = the tick (= the stamp of its tau)", per_step=False, modes=("free",)),
    TopicInfo("/{ns}/pose", POSE, "vessel_sim", "RViz / Foxglove, recorder",
              "visualisation: raw pose as PoseStamped (yaw quaternion), every visualization_period steps", per_step=False),
    TopicInfo("/{ns}/path", PATH, "vessel_sim", "RViz / Foxglove, recorder",
              "visualisation: trail of past poses, every visualization_period steps", per_step=False),
    TopicInfo("/{ns}/odom", ODOMETRY, "vessel_sim", "RViz / Foxglove / PlotJuggler, recorder",
              "visualisation: pose in world (x, y [m], yaw quaternion), twist in {ns}/base_link (surge, sway "
              "[m/s], yaw rate [rad/s]), child_frame_id {ns}/base_link, every visualization_period steps",
              per_step=False),
    TopicInfo("/{ns}/plant/odom", ODOMETRY, "the outside plant", "plant_adapter",
              "free-running mode, a follower with an outside plant (docs/plant_contract.md): its state, pose in "
              "world (x, y [m], yaw quaternion), twist in {ns}/base_link (surge, sway [m/s], yaw rate [rad/s]), "
              "child_frame_id {ns}/base_link, stamped, at least once a control period; not recorded (eta, vbar, v "
              "are)", per_step=False, modes=("free",), outside=True),
    TopicInfo("/leader/p0", VECTOR3, "leader", "controllers with b_i > 0, recorder, live_view",
              "leader output p0(t_k), layout of eta"),
    TopicInfo("/leader/p0_dot", TWIST, "leader", "controllers with b_i > 0, recorder",
              "exact p0_dot(t_k), layout of vbar"),
    TopicInfo("/leader/pose", POSE, "leader", "RViz / Foxglove, recorder",
              "visualisation: p0 as PoseStamped", per_step=False),
    TopicInfo("/leader/path", PATH, "leader", "RViz / Foxglove, recorder",
              "visualisation: trail of p0", per_step=False),
    TopicInfo("/lockstep/tick", CLOCK, "lockstep", "leader, recorder",
              "start of step k: clock = t_k (reliable: the handshake does not rest on /clock)", modes=("lockstep",)),
    TopicInfo("/lockstep/recorded", CLOCK, "recorder", "lockstep",
              "last step the recorder holds completely: clock = t_k", per_step=False, modes=("lockstep",)),
    TopicInfo(INTRUDERS_TOPIC, DIAGNOSTICS, "monitor", "recorder",
              "graph monitor: an unexpected publisher on a control topic, level ERROR, "
              "values node / topic / expected", per_step=False),
    TopicInfo("/clock", CLOCK, "lockstep", "every node (use_sim_time), recorder",
              "sim time t_k, best effort as by ROS convention", per_step=False, modes=("lockstep",)),
    TopicInfo("/fleet/start", CLOCK, "fleet_clock", "every node, recorder",
              "free-running mode: clock = the system time (ns since the epoch) of fleet time 0; every stamp of the "
              "run is fleet time since that instant", per_step=False, modes=("free",)),
    TopicInfo("/fleet/stop", CLOCK, "fleet_clock", "every node, recorder",
              "free-running mode: clock = the fleet time after which no node ticks (end of run or Ctrl-C)",
              per_step=False, modes=("free",)),
    TopicInfo("/fleet/connections", DIAGNOSTICS, "every node", "fleet_clock, recorder",
              "free-running mode: per node (status.name), per endpoint (key 'pub <topic>' / 'sub <topic>'): the "
              "matched count and each matched peer node with the system time [ns] it matched; key 'created': "
              "the system time the node's process started; latched, on change", per_step=False, modes=("free",)),
    TopicInfo("/fleet/connected", DIAGNOSTICS, "fleet_clock", "recorder, check, report",
              "free-running mode: one status per edge of the run's graph (name = topic, values publisher, "
              "subscriber, connect_s = seconds from the later endpoint's start until both sides matched), "
              "published when every edge is matched: before /fleet/start, and again for a respawned node's "
              "edges (key 'node', 'fleet_time')", per_step=False, modes=("free",)),
    TopicInfo("/fleet/restarts", DIAGNOSTICS, "fault_resume, respawned controllers and quantizers",
              "recorder, check", "free-running mode with --respawn: one status per event (name = the node; key "
              "'event' = killed (key 'fleet_time') or resumed (key 'from' = the fleet time it acts from, and "
              "the state it resumed from: 'thetahat', or 'memory'))", per_step=False, modes=("free",)),
    TopicInfo(LINKS_TOPIC, DIAGNOSTICS, "lockstep", "recorder, check, report",
              "multi-host runs with loss or rate faults: once, when the fleet has stopped, one status per host: "
              "the configured fault and what its link did (packets the loss rule saw and dropped, bytes, packets "
              "and queue drops through the rate limit, per direction tx / rx)", per_step=False, modes=("lockstep",)),
    TopicInfo(LINKS_TOPIC, DIAGNOSTICS, "fleet_clock", "recorder, check, report",
              "as in lockstep mode", per_step=False, modes=("free",)),
    TopicInfo("/diagnostics", DIAGNOSTICS, "controllers, recorder", "fleet_clock, recorder, rqt_robot_monitor",
              "free-running mode: node status (inputs held, stale inputs with their age), 1 Hz and on change",
              per_step=False, modes=("free",)),
)


#: Leaves of the visualization topics (``--visualize``), the leader's and vessel_sim's.
VISUAL_LEAVES = ("pose", "path", "odom")


def follower_topic(ns: str, leaf: str) -> str:
    return f"/{ns}/{leaf}"


@dataclass(frozen=True)
class Topology:
    """Which topics a run has, from the follower names and the graph."""

    followers: tuple[str, ...]
    neighbours: tuple[tuple[str, ...], ...]
    receives_leader: tuple[bool, ...]
    cyclic: bool
    visualization: bool
    mode: str = "lockstep"
    #: the run publishes the derived values (DERIVED_LEAVES; the scenario's publish_derived)
    derived: bool = True
    #: followers whose plant is an outside program (free mode only): vessel_sim's visualisation topics go
    outside_plants: tuple[str, ...] = ()
    #: free mode under a policy with own_q current: the quantizers hand q on board (``*_local`` topics)
    local_q: bool = False

    def _left_out(self, info: TopicInfo) -> bool:
        """A row of the table this run does not have (other mode, outside-plant only, no cycle, no
        visualization, no derived)."""
        leaf = info.name.rsplit("/", 1)[-1]
        return (self.mode not in info.modes or info.outside
                or (leaf.endswith("_sweep") and not self.cyclic)
                or (leaf.endswith("_local") and not self.local_q)
                or (leaf in VISUAL_LEAVES and not self.visualization)
                or ("{ns}" in info.name and leaf in DERIVED_LEAVES and not self.derived))

    def topics(self) -> list[tuple[str, str]]:
        """(name, type) of every topic of the run, in a stable order."""
        out: list[tuple[str, str]] = []
        for info in TOPIC_TABLE:
            if self._left_out(info):
                continue
            if "{ns}" in info.name:
                out.extend((info.name.format(ns=ns), info.type) for ns in self.followers
                           if not (info.publisher == PLANT_NODE and info.name.rsplit("/", 1)[-1] in VISUAL_LEAVES
                                   and ns in self.outside_plants))
            else:
                out.append((info.name, info.type))
        return out

    def per_step_topics(self) -> list[str]:
        """Topics carrying exactly one message per control step (none in the free-running mode)."""
        names: list[str] = []
        if self.mode != "lockstep":
            return names
        for info in TOPIC_TABLE:
            if not info.per_step or self._left_out(info):
                continue
            if "{ns}" in info.name:
                names.extend(info.name.format(ns=ns) for ns in self.followers)
            else:
                names.append(info.name)
        return names

    def control_publishers(self) -> dict[str, str]:
        """Each control topic of the run (CONTROL_LEAVES) -> the fully qualified node that publishes it."""
        out = {}
        for info in TOPIC_TABLE:
            if info.name.rsplit("/", 1)[-1] not in CONTROL_LEAVES or self.mode not in info.modes:
                continue
            if self._left_out(info):
                continue
            if "{ns}" in info.name:
                for ns in self.followers:
                    out[info.name.format(ns=ns)] = f"/{ns}/{info.publisher}"
            elif info.publisher in (LOCKSTEP_NODE, FLEET_CLOCK_NODE):  # the supervisor's node, in /
                out[info.name] = f"/{info.publisher}"
            else:
                out[info.name] = f"{info.name.rsplit('/', 1)[0]}/{info.publisher}"
        return out

    def controller_inputs(self, i: int) -> list[str]:
        """Every topic controller i subscribes to (what row i of A and b_i allow; fleet_core.layouts)."""
        return controller_inputs(self.followers[i], self.neighbours[i], self.receives_leader[i],
                                 local_q=self.local_q, sweeps=self.cyclic and self.mode == "lockstep")


def topology_of(names: Sequence[str], neighbours: Sequence[Sequence[str]], receives_leader: Sequence[bool],
                *, cyclic: bool, visualization: bool = False, mode: str = "lockstep", derived: bool = True,
                outside_plants: Sequence[str] = (), local_q: bool = False) -> Topology:
    return Topology(tuple(names), tuple(tuple(n) for n in neighbours), tuple(receives_leader),
                    cyclic, visualization, mode, derived, tuple(outside_plants), local_q)

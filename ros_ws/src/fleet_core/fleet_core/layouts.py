"""Which quantity goes into which message field: the one table of the message layouts.

Pure Python (no rclpy, no message classes): the nodes' converters
(``fleet_ros.wire``, ``fleet_ros.stamped_io``), the topic table
(``fleet_ros.topics``), the recorder's and player's checks and the offline
analysis (``fleet_analysis``) all read it, so a field moves in one place.

Every quantity of the paper is three float64 values carried in three float64
fields of a standard common_interfaces message, stamped t_k (header.stamp):
the conversion is exact, which is what makes a distributed run bit-identical
to the in-process one. Vectors use the geometry_msgs type whose fields name
their axes; the adaptive law's scalars (thetahat, thetahat_dot, kappa), which
are no vector in any frame, are a ``sensor_msgs/JointState`` with ``name`` =
the three names and ``position`` = the three values: the one stamped
common_interfaces message that names each float64 it carries (PlotJuggler and
Foxglove plot it by those names).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .flat import ParamDecl

VECTOR3 = "geometry_msgs/msg/Vector3Stamped"
TWIST = "geometry_msgs/msg/TwistStamped"
ACCEL = "geometry_msgs/msg/AccelStamped"
WRENCH = "geometry_msgs/msg/WrenchStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
#: The field of a JointState that holds the named values (``name[i]`` names ``position[i]``).
NAMED_VALUES_FIELD = "position"


@dataclass(frozen=True)
class MessageLayout:
    """Where the three values of a quantity sit in a message type (leaf field paths)."""

    msgtype: str
    fields: tuple[str, str, str]


#: message type -> its layout; (x, y, psi)-like triples go into (x, y) linear and z angular
LAYOUTS: dict[str, MessageLayout] = {
    VECTOR3: MessageLayout(VECTOR3, ("vector.x", "vector.y", "vector.z")),
    TWIST: MessageLayout(TWIST, ("twist.linear.x", "twist.linear.y", "twist.angular.z")),
    ACCEL: MessageLayout(ACCEL, ("accel.linear.x", "accel.linear.y", "accel.angular.z")),
    WRENCH: MessageLayout(WRENCH, ("wrench.force.x", "wrench.force.y", "wrench.torque.z")),
}


@dataclass(frozen=True)
class Quantity:
    """One quantity of a follower (topic ``/<ns>/<leaf>``) or of the leader (``/leader/<leaf>``)."""

    leaf: str
    msgtype: str
    #: what each of the three values is, in field order
    values: tuple[str, str, str]
    #: unit of each value
    units: tuple[str, str, str]
    #: header.frame_id ("{ns}" is the follower namespace); "" for values that are not in a frame
    frame: str
    #: what the quantity is (the paper's name and equation)
    meaning: str
    #: the node that publishes it (``/<ns>/<node>``; the leader's: ``/leader/leader``)
    node: str
    #: True for the samples t_0 .. t_K (K + 1 messages in a run of K steps)
    sample: bool = False
    #: False for the neighbour-iteration topics (S - 1 messages a step on cyclic graphs only)
    per_step: bool = True
    #: True for the values check and report derive from the other topics when a run does not publish them
    #: (the scenario's ``publish_derived: false``): nothing else in the fleet reads them
    derived: bool = False

    @property
    def named(self) -> bool:
        """True for values carried by name (a JointState: name = values, position = the values)."""
        return self.msgtype == JOINT_STATE

    @property
    def fields(self) -> tuple[str, ...]:
        """Leaf fields holding the values: three float64 fields, or the one float64[3] of a named quantity."""
        return (NAMED_VALUES_FIELD,) if self.named else LAYOUTS[self.msgtype].fields


WORLD = "world"
BODY = "{ns}/base_link"
POSE3, POSE_UNITS = ("x", "y", "psi"), ("m", "m", "rad")
EARTH_VEL, VEL_UNITS = ("x_dot", "y_dot", "r"), ("m/s", "m/s", "rad/s")
EARTH_ACC, ACC_UNITS = ("x_ddot", "y_ddot", "r_dot"), ("m/s^2", "m/s^2", "rad/s^2")

#: The follower quantities, in the order of the topic table.
FOLLOWER_QUANTITIES: dict[str, Quantity] = {q.leaf: q for q in (
    Quantity("eta", VECTOR3, POSE3, POSE_UNITS, WORLD,
             "pose eta (1): position in the world plane, heading psi about z (unwrapped)", node="vessel_sim",
             sample=True),
    Quantity("vbar", TWIST, EARTH_VEL, VEL_UNITS, WORLD,
             "Earth-frame velocity vbar = J(psi) v (world axes)", node="vessel_sim", sample=True),
    Quantity("v", TWIST, ("surge", "sway", "yaw rate"), VEL_UNITS, BODY,
             "body velocity v (1): surge, sway along the hull axes, yaw rate", node="vessel_sim", sample=True,
             derived=True),
    Quantity("q_eta", VECTOR3, POSE3, POSE_UNITS, WORLD, "quantized pose q(eta) (44)", node="quantizer", sample=True),
    Quantity("q_vbar", TWIST, EARTH_VEL, VEL_UNITS, WORLD, "quantized Earth-frame velocity q(vbar) (44)",
             node="quantizer", sample=True),
    Quantity("alpha", TWIST, EARTH_VEL, VEL_UNITS, WORLD, "stabilising function alpha (24), world axes",
             node="controller"),
    Quantity("alpha_dot", ACCEL, EARTH_ACC, ACC_UNITS, WORLD, "alpha_dot (26), world axes", node="controller"),
    Quantity("alpha_sweep", TWIST, EARTH_VEL, VEL_UNITS, WORLD,
             "neighbour-iteration iterates of alpha (cyclic graphs)", node="controller", per_step=False),
    Quantity("alpha_dot_sweep", ACCEL, EARTH_ACC, ACC_UNITS, WORLD,
             "neighbour-iteration iterates of alpha_dot (cyclic graphs)", node="controller", per_step=False),
    Quantity("tau", WRENCH, ("surge force", "sway force", "yaw moment"), ("N", "N", "N m"), BODY,
             "control input tau (20), in the BODY frame (hull axes), held over [t_k, t_k+T)", node="controller"),
    Quantity("e1", VECTOR3, POSE3, POSE_UNITS, WORLD, "tracking error e1 (22), world axes", node="controller",
             derived=True),
    Quantity("e2", VECTOR3, EARTH_VEL, VEL_UNITS, WORLD, "velocity error e2 = q(vbar) - alpha (23), world axes",
             node="controller", derived=True),
    Quantity("thetahat", JOINT_STATE, ("thetahat", "thetahat_dot", "kappa"), ("1", "1/s", "1/s per unit of gamma"), "",
             "adaptive estimate thetahat used at t_k, thetahat_dot (21), kappa (25): scalars, no frame",
             node="controller", derived=True),
)}
#: The leader's quantities (topics /leader/<leaf>).
LEADER_QUANTITIES: dict[str, Quantity] = {q.leaf: q for q in (
    Quantity("p0", VECTOR3, POSE3, POSE_UNITS, WORLD, "leader output p0(t_k)", node="leader"),
    Quantity("p0_dot", TWIST, ("x_dot", "y_dot", "psi_dot"), VEL_UNITS, WORLD, "leader velocity p0_dot(t_k)",
             node="leader"),
)}

#: Follower leaves carrying t_0 .. t_K.
SAMPLE_LEAVES: tuple[str, ...] = tuple(q.leaf for q in FOLLOWER_QUANTITIES.values() if q.sample)
#: Follower leaves with one message per step.
STEP_LEAVES: tuple[str, ...] = tuple(q.leaf for q in FOLLOWER_QUANTITIES.values() if q.per_step)
#: Follower leaves of the neighbour iteration (cyclic graphs).
SWEEP_LEAVES: tuple[str, ...] = tuple(q.leaf for q in FOLLOWER_QUANTITIES.values() if not q.per_step)
#: Follower leaves a run publishes only with ``publish_derived: true`` (check and report derive them otherwise).
DERIVED_LEAVES: tuple[str, ...] = tuple(q.leaf for q in FOLLOWER_QUANTITIES.values() if q.derived)
#: Whether a node publishes them: the scenario's ``publish_derived`` (its default) and the plant's, the
#: controller's and the outside-plant adapter's parameter of that name.
PUBLISH_DERIVED = ParamDecl(
    "publish_derived", True, "publish the values nothing in the fleet reads (controller: e1, e2, thetahat; plant: "
    "v); false saves their messages, and check and report derive them from the recorded inputs")


def controller_inputs(ns: str, neighbours: Sequence[str], receives_leader: bool, *, local_q: bool = False,
                      sweeps: bool = False) -> list[str]:
    """Every topic controller ``ns`` subscribes to, in the order its kernels take them (the order of the
    stamps it records on ``/<ns>/input_stamps`` in the free-running mode).

    Its own q(eta), q(vbar) (read on board, ``q_*_local``, with ``local_q``); per in-neighbour (row i of A)
    its q(eta), q(vbar) and alpha, alpha_dot (the iterates ``alpha_sweep``, ``alpha_dot_sweep`` with
    ``sweeps``: lockstep over a graph with cycles); p0, p0_dot when b_i > 0. The node's subscriptions
    (fleet_ros.topics) and the offline check (fleet_analysis) both take them from here.
    """
    own = "_local" if local_q else ""
    alpha = ("alpha_sweep", "alpha_dot_sweep") if sweeps else ("alpha", "alpha_dot")
    out = [f"/{ns}/q_eta{own}", f"/{ns}/q_vbar{own}"]
    for k in neighbours:
        out += [f"/{k}/q_eta", f"/{k}/q_vbar", *(f"/{k}/{leaf}" for leaf in alpha)]
    if receives_leader:
        out += [f"/leader/{leaf}" for leaf in LEADER_QUANTITIES]
    return out

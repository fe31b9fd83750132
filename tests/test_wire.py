"""fleet_ros.wire: the nodes' serialized CDR against rclpy's and rosbags' serializers, bit for bit.

The fast path must give exactly the bytes rclpy would publish for the same
message object (so a recorded bag reads the same whatever published it), and
read back exactly the stamp and values it wrote (-0.0, subnormals and the
largest doubles included, compared as uint64). A message laid out in any
other way (another frame_id, extra fields set, a foreign serializer's
padding) must still read right through the slow path; a malformed or
non-finite one is a MessageError naming the topic.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped, WrenchStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from fleet_core.layouts import FOLLOWER_QUANTITIES, LAYOUTS  # noqa: E402
from fleet_ros.stamps import MessageError, lockstep_step, type_name  # noqa: E402
from fleet_ros.wire import StampedWire, StatusWire, clock_wire, layout_wire, named_wire  # noqa: E402

TYPES = (Vector3Stamped, TwistStamped, AccelStamped, WrenchStamped)
#: values whose bits are easy to lose: signed zero, a subnormal, the extremes
HARD = ((-0.0, 5e-324, 1.7976931348623157e308), (0.1, -2.5, 3.0e-9), (0.0, -1.7976931348623157e308, -5e-324))
STAMPS_NS = (0, 1, 123_456_789_012, 2**31 * 1_000_000_000 - 1)


def bits(values: tuple[float, ...]) -> list[int]:
    return np.asarray(values, dtype=np.float64).view(np.uint64).tolist()


def message(msg_type: type, ns: int, values: tuple[float, ...], frame: str) -> object:
    msg = msg_type()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    for path, v in zip(LAYOUTS[type_name(msg_type)].fields, values):
        parent, _, leaf = path.rpartition(".")
        obj = msg
        for part in parent.split("."):
            obj = getattr(obj, part)
        setattr(obj, leaf, v)
    return msg


@pytest.mark.parametrize("msg_type", TYPES, ids=lambda t: t.__name__)
@pytest.mark.parametrize("frame", ["world", "vessel_1/base_link", ""])
def test_encode_is_rclpy_serialization_and_decodes_to_the_same_bits(msg_type: type, frame: str) -> None:
    wire = layout_wire(msg_type, frame)
    for ns in STAMPS_NS:
        for values in HARD:
            data = wire.encode(ns, values)
            assert data == StampedWire.encode(wire, ns, values)  # the three-value encoder is the general one
            expected = message(msg_type, ns, values, frame)
            # rclpy's own bytes, but for the padding it leaves uninitialised (ours is zero)
            theirs = bytes(serialize_message(expected))
            assert len(data) == len(theirs)
            assert deserialize_message(data, msg_type) == expected
            got_ns, got = wire.decode(data, "t")
            assert got_ns == ns and bits(got) == bits(values)
            # and rclpy reads the same message from these bytes
            back = deserialize_message(data, msg_type)
            assert back.header.frame_id == frame
            assert back.header.stamp.sec * 1_000_000_000 + back.header.stamp.nanosec == ns


def test_every_process_writes_the_same_bytes_with_zero_padding() -> None:
    """Two wires of one type (two processes) give identical bytes: padding carries nothing and is zero."""
    import subprocess
    import sys

    code = ("import sys; from geometry_msgs.msg import TwistStamped; from fleet_ros.wire import layout_wire; "
            "sys.stdout.write(layout_wire(TwistStamped).encode(123, (1.0, -0.0, 2.5)).hex())")
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    mine = layout_wire(TwistStamped).encode(123, (1.0, -0.0, 2.5))
    assert bytes.fromhex(other.stdout) == mine
    # after the stamp, the frame_id "world" + NUL (body bytes 8..18); the 6 bytes up to the first
    # float64 (body byte 24) are padding, zero
    assert mine[4 + 8:4 + 18] == struct.pack("<I", 6) + b"world\0"
    assert mine[4 + 18:4 + 24] == bytes(6)


def test_other_layouts_take_the_slow_path_and_read_right() -> None:
    wire = layout_wire(TwistStamped, "world")
    values = (-0.0, 1.25, -7.5)
    # another frame_id: other length, other offsets
    other = message(TwistStamped, 42, values, "a_much_longer_frame_name")
    ns, got = wire.decode(bytes(serialize_message(other)), "t")
    assert ns == 42 and bits(got) == bits(values)
    # a field outside the layout set: the bytes differ from ours, the values do not
    other = message(TwistStamped, 43, values, "world")
    other.twist.linear.z = 9.0
    data = bytes(serialize_message(other))
    assert data != wire.encode(43, values)
    ns, got = wire.decode(data, "t")
    assert ns == 43 and bits(got) == bits(values)
    # padding written differently by another serializer: same message, other bytes
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    foreign = store.serialize_cdr(store.deserialize_cdr(wire.encode(44, values), type_name(TwistStamped)),
                                  type_name(TwistStamped))
    ns, got = wire.decode(bytes(foreign), "t")
    assert ns == 44 and bits(got) == bits(values)


def test_malformed_and_non_finite_messages_are_named_errors() -> None:
    wire = layout_wire(WrenchStamped, "vessel_2/base_link")
    good = wire.encode(7, (1.0, 2.0, 3.0))
    for bad in (good[:-3], b"", b"\x00\x01\x00\x00" + b"\xff" * 8):
        with pytest.raises(MessageError, match="on /vessel_2/tau: not a geometry_msgs/msg/WrenchStamped"):
            wire.decode(bad, "message on /vessel_2/tau")
    for value in (float("nan"), float("inf"), -float("inf")):
        data = wire.encode(7, (1.0, value, 3.0))
        with pytest.raises(MessageError, match="on /vessel_2/tau: non-finite"):
            wire.decode(data, "message on /vessel_2/tau")
    # a non-finite value in another layout (slow path) is refused the same way
    other = message(WrenchStamped, 7, (1.0, 2.0, float("nan")), "elsewhere")
    with pytest.raises(MessageError, match="non-finite"):
        wire.decode(bytes(serialize_message(other)), "message on /vessel_2/tau")


def test_named_values_are_a_joint_state_that_rosbags_reads() -> None:
    from rosbags.typesys import Stores, get_typestore

    wire = named_wire("thetahat")
    names = list(FOLLOWER_QUANTITIES["thetahat"].values)
    values = (-0.0, 0.3, 5e-324)
    data = wire.encode(10_000_000, values)
    # the exact message length (rclpy's serializer reports a longer estimate for a JointState)
    store_msg = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert list(store_msg.name) == names and bits(tuple(store_msg.position)) == bits(values)
    assert len(store_msg.velocity) == 0 and len(store_msg.effort) == 0
    back = deserialize_message(data, JointState)
    assert list(back.name) == names and bits(tuple(back.position)) == bits(values)
    ns, got = wire.decode(data, "t")
    assert ns == 10_000_000 and bits(got) == bits(values)
    # other names are not the quantity
    other = JointState(name=["a", "b", "c"], position=[1.0, 2.0, 3.0])
    with pytest.raises(MessageError, match="names"):
        wire.decode(bytes(serialize_message(other)), "t")


def test_clock_wire_carries_only_the_stamp() -> None:
    from rosgraph_msgs.msg import Clock

    wire = clock_wire()
    for ns in STAMPS_NS:
        data = wire.encode(ns, ())
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        assert data == bytes(serialize_message(msg))  # no padding in a Clock: the very same bytes
        assert wire.decode(data, "t") == (ns, ())
    assert struct.unpack_from("<iI", wire.encode(3_000_000_001, ()), 4) == (3, 1)


def test_lockstep_stamp_guard() -> None:
    """One guard for every lockstep subscriber: a bad stamp, replayed history, a stale or unexpected step."""
    log: list[str] = []
    T = 10_000_000
    assert lockstep_step(3 * T, T, "tau", log.append) == 3 and log == []
    assert lockstep_step(3 * T + 1, T, "tau", log.append) is None
    assert log[-1].startswith("ignored tau: stamp 0.030000001 is not a multiple")
    # before the first step of a resumed node: ignored without a word
    assert lockstep_step(2 * T, T, "q", log.append, current=5, first=4) is None and len(log) == 1
    # an older step than the one under way: logged
    assert lockstep_step(4 * T, T, "q", log.append, current=5, first=4) is None
    assert log[-1] == "ignored q for step 4: step 5 is under way"
    assert lockstep_step(7 * T, T, "q", log.append, current=5) == 7  # a later step is kept for later
    # exact: only the expected step
    assert lockstep_step(6 * T, T, "tick", log.append, current=5, exact=True) is None
    assert log[-1] == "ignored tick for step 6: expected step 5"
    assert lockstep_step(5 * T, T, "tick", log.append, current=5, exact=True) == 5


@pytest.mark.parametrize("frame", ["", "world", "ab"])
def test_status_wire_is_rclpys_diagnostic_array_but_for_zero_padding(frame: str) -> None:
    """A controller's input_stamps as StatusWire writes it: what rclpy serializes for the same message (every
    byte equal, but for alignment padding, which StatusWire zeroes and rclpy leaves as it finds it), for
    strings of every length modulo 4 (empty ones included), and rclpy and rosbags read it back."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from fleet_bag.typesupport import jazzy_typestore

    store = jazzy_typestore()
    keys = ["/vessel_1/q_eta", "/vessel_1/q_vbar", "/leader/p0", "adapt", "k"]
    for name, hw in (("/vessel_1/controller", "vessel_1"), ("/c", ""), ("/abc", "xy")):
        wire = StatusWire(name, hw, keys, frame=frame)
        for ns, level, text, values in (
                (0, DiagnosticStatus.OK, "", [b"-1", b"0", b"12", b"1", b""]),
                (123_456_789_012, DiagnosticStatus.WARN, "stale: /leader/p0", [b"123", b"4567", b"89", b"off", b"x"]),
                (2**31 * 1_000_000_000 - 1, DiagnosticStatus.ERROR, "abc", [b"1" * n for n in range(5)])):
            data = wire.encode(ns, level, text, values)
            msg = DiagnosticArray()
            msg.header.frame_id = frame
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            msg.status = [DiagnosticStatus(level=level, name=name, message=text, hardware_id=hw,
                                           values=[KeyValue(key=k, value=v.decode()) for k, v in zip(keys, values)])]
            ref = bytes(serialize_message(msg))
            assert len(data) == len(ref)
            assert all(a == b or a == 0 for a, b in zip(data, ref)), "a byte other than padding differs"
            assert deserialize_message(data, DiagnosticArray) == msg
            back = store.deserialize_cdr(data, "diagnostic_msgs/msg/DiagnosticArray")
            assert [(kv.key, kv.value) for kv in back.status[0].values] == [(k, v.decode()) for k, v in zip(keys, values)]
            assert (back.status[0].message, back.header.stamp.sec) == (text, ns // 1_000_000_000)
    with pytest.raises(ValueError, match="5 values expected"):
        wire.encode(0, DiagnosticStatus.OK, "", [b"1"])

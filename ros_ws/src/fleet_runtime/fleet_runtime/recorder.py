"""recorder: writes every topic of a run into a rosbag2 (MCAP) directory.

Subscriptions take serialized CDR (``raw=True``): nothing is deserialized on
the way to disk. The log time of a message is its header stamp (sim time
t_k), so the bag is ordered by sim time whatever the transport did; the
offered QoS of each topic's publishers is recorded as ``ros2 bag record``
does. For the per-step topics it checks the sequence as it records (each
message the next step, none missing or repeated) and publishes, on
``/lockstep/recorded``, the last step it holds completely, which lets the
lockstep node bound the recorder's lag. On shutdown (SIGINT/SIGTERM) it
closes the bag, so an interrupted run still leaves a complete, readable bag.
"""

from __future__ import annotations

import importlib
import json
import struct
from pathlib import Path
from typing import Any

from rclpy.clock import Clock as RosClock
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.clock_type import ClockType
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock

from fleet_bag import BagWriter, QosSpec
from fleet_ros.connections import ConnectionReport
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, ConfigError, ParamSpec, declare
from fleet_ros.recording import qos_spec
from fleet_ros.qos import CLOCK_QOS, DIAGNOSTICS_QOS, DIAGNOSTICS_READ_QOS, INPUT_BEST_EFFORT_QOS, RECORD_QOS, STEP_QOS
from fleet_ros.topics import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, RECORDER_PROGRESS_TOPIC
from fleet_ros.wire import clock_wire

PARAMS = COMMON_PARAMS + (
    ParamSpec("output", "", "bag directory to create (must not exist)"),
    ParamSpec("topics", [""], "topics to record"),
    ParamSpec("types", [""], "message type of each topic (pkg/msg/Name), in the order of topics"),
    ParamSpec("per_step_topics", [""], "topics carrying one message per step (checked for gaps)"),
    ParamSpec("result_topics", [""], "per-step topics whose message stamped t_(k+1) closes step k (plant states)"),
    ParamSpec("steps", 0, "steps of the run (0: unknown); the last one is always reported", 0, 2**62),
    ParamSpec("progress_every", 10, "publish /lockstep/recorded every this many complete steps", 1, 10**6),
    ParamSpec("metadata", [""], "key=value strings stored as MCAP metadata and in metadata.yaml custom_data"),
    ParamSpec("attachments", [""], "files stored as MCAP attachments (scenario, parameters)"),
    ParamSpec("ready_topics", [""], "free mode: topics whose first message must be in before the recorder "
              "reports ready on /diagnostics (the run starts then)"),
    ParamSpec("best_effort_topics", [""], "topics read best effort (their writers send best effort: a policy "
              "with reliability best_effort, fleet_core.communication)"),
)

_STAMP = struct.Struct("<iI")


def get_message(msgtype: str) -> Any:
    """The Python class of ``pkg/msg/Name`` (rosidl_runtime_py is not in the PyPI wheels)."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class RecorderNode(Node):
    """Recorder of a run; see the module docstring."""

    def __init__(self, *, node_name: str = "recorder", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.period_ns = round(float(values["control_period"]) * 1e9)
        topics = [t for t in values["topics"] if t]
        types = [t for t in values["types"] if t]
        if not topics or len(topics) != len(types):
            raise ConfigError(f"{self.get_fully_qualified_name()}: topics and types must be non-empty and of equal length")
        output = str(values["output"])
        if not output:
            raise ConfigError(f"{self.get_fully_qualified_name()}: parameter output is empty")
        if Path(output).exists():
            raise ConfigError(f"{self.get_fully_qualified_name()}: output {output} exists already")
        metadata = {}
        for item in values["metadata"]:
            if item:
                key, _, val = item.partition("=")
                metadata[key] = val
        attachments = {}
        for path in values["attachments"]:
            if path:
                try:
                    attachments[Path(path).name] = Path(path).read_bytes()
                except OSError as exc:
                    raise ConfigError(f"attachment {path}: {exc.strerror}") from exc
        self.types = dict(zip(topics, types))
        try:  # resolve every type before the bag exists, so a bad one leaves nothing behind
            classes = {topic: get_message(t) for topic, t in self.types.items()}
        except (ValueError, ImportError, AttributeError) as exc:
            raise ConfigError(f"{self.get_fully_qualified_name()}: unknown message type in types: {exc}") from exc
        # fsynced in the writer's own thread: under `--group all` the recorder shares its executor with the loop,
        # and a busy disk once took 1.1-1.2 s for an fsync (fleet_bag.writer, background_sync)
        self.writer = BagWriter(Path(output), metadata=metadata, attachments=attachments, background_sync=True)
        self.writer.open()
        self.added: set[str] = set()
        per_step = [t for t in values["per_step_topics"] if t]
        result = {t for t in values["result_topics"] if t}
        # a plant publishes the state at t_0 before step 0 and t_(k+1) as the result of step k
        self.offset: dict[str, int] = {t: (1 if t in result else 0) for t in per_step}
        self.last_step: dict[str, int] = {t: -1 - self.offset[t] for t in per_step}
        self.first_step: dict[str, int] = {}
        self.anomalies: list[str] = []
        #: samples DDS reports lost per topic (a reliable writer dropped them from its history
        #: before this reader had them: a depth-1 topic while the recorder was starved of CPU)
        self.lost: dict[str, int] = {}
        self.complete = -1
        # per-step topics not yet past the complete step: the minimum is recomputed only when
        # the last of them moves on (once a step, not on every message)
        self.behind = len(self.last_step)
        self.steps = int(values["steps"])
        self.progress_every = int(values["progress_every"])
        self.reported = -1
        if per_step:  # lockstep: the step master bounds the recorder's lag by this progress
            self.pub_progress = self.create_publisher(Clock, RECORDER_PROGRESS_TOPIC, STEP_QOS)
            self.progress_wire = clock_wire()
            # wall-clock timer: after the last tick no /clock arrives to drive a sim-time one
            self.progress_timer = self.create_timer(0.05, self._on_timer,
                                                    clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.awaiting = {t for t in values["ready_topics"] if t}
        if self.awaiting:  # free-running: readiness, and what each subscription matched (fleet_ros.connections)
            self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
            self.diag_timer = self.create_timer(0.5, self._report_ready)
            self.connections = ConnectionReport(self)
        self.subs = []
        best_effort = {t for t in values["best_effort_topics"] if t}
        for topic in topics:
            # a transient-local reader does not match the volatile writers of these two
            qos = {CLOCK_TOPIC: CLOCK_QOS, DIAGNOSTICS_TOPIC: DIAGNOSTICS_READ_QOS}.get(
                topic, INPUT_BEST_EFFORT_QOS if topic in best_effort else RECORD_QOS)
            self.subs.append(self.create_subscription(
                classes[topic], topic, self._callback(topic), qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(message_lost=self._lost_callback(topic))))

    def _add_topic(self, topic: str) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        offered = [qos_spec(info.qos_profile) for info in infos] or [QosSpec()]
        self.writer.add_topic(topic, self.types[topic], offered)
        self.added.add(topic)

    def _callback(self, topic: str) -> Any:
        write = self.writer.write
        period_ns = self.period_ns
        tracked = topic in self.last_step
        last_step = self.last_step
        offset = self.offset.get(topic, 0)

        def on_message(data: bytes) -> None:
            if topic not in self.added:
                self._add_topic(topic)
                if topic in self.awaiting:
                    self.awaiting.discard(topic)
                    if not self.awaiting:
                        self._report_ready()
            sec, nsec = _STAMP.unpack_from(data, 4)
            stamp = sec * 1_000_000_000 + nsec
            write(topic, stamp, data)
            if tracked:
                k = stamp // period_ns - offset
                prev = last_step[topic]
                if topic not in self.first_step:
                    self.first_step[topic] = k
                    if k != -offset:
                        self.anomalies.append(f"{topic}: first message is step {k}")
                elif k != prev + 1:
                    self.anomalies.append(f"{topic}: step {k} after step {prev}")
                last_step[topic] = k
                complete = self.complete
                if prev <= complete < k:
                    self.behind -= 1
                    if not self.behind:
                        self._update_complete()
                elif k <= complete < prev:  # moved back (an anomaly, recorded above)
                    self.behind += 1

        return on_message

    def _lost_callback(self, topic: str) -> Any:
        def on_lost(info: Any) -> None:
            self.lost[topic] = int(info.total_count)
            self.get_logger().warning(f"{topic}: DDS reports {info.total_count} sample(s) lost for the recording "
                                      f"(+{info.total_count_change})")

        return on_lost

    def _update_complete(self) -> None:
        complete = min(self.last_step.values(), default=-1)
        self.behind = sum(1 for s in self.last_step.values() if s <= complete)
        if complete > self.complete:
            old, self.complete = self.complete, complete
            if (complete // self.progress_every != old // self.progress_every
                    or complete >= self.steps - 1):
                self._report_progress()

    def _report_progress(self) -> None:
        self.reported = self.complete
        self.pub_progress.publish(self.progress_wire.encode(self.complete * self.period_ns, ()))

    def _report_ready(self) -> None:
        """/diagnostics: ready once the first message of every ready topic is in."""
        waiting = sorted(self.awaiting)
        status = DiagnosticStatus(
            name=self.get_fully_qualified_name(), level=DiagnosticStatus.WARN if waiting else DiagnosticStatus.OK,
            message=("waiting for: " + ", ".join(waiting[:5]) + (" ..." if len(waiting) > 5 else "")) if waiting
            else "ready", values=[KeyValue(key="ready", value=str(not waiting).lower())])
        self.pub_diag.publish(DiagnosticArray(status=[status]))

    def _on_timer(self) -> None:
        # a run that stops between two reports (Ctrl-C) still learns the last complete step
        if self.complete > self.reported:
            self._report_progress()
        self.writer.flush_if_due()  # the open chunk to disk (fsync) at least once a second

    def drain(self, quiet_s: float = 0.3, limit_s: float = 5.0) -> int:
        """Take what is still queued for the recorder (a backlog after a stall) before the bag closes.

        The supervisor stops the recorder last, once every other node has
        exited, so nothing new arrives: spin until no message came for
        ``quiet_s`` (at most ``limit_s``). Returns the messages taken.
        """
        import time

        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        start = self.writer.message_count
        try:
            deadline = time.monotonic() + limit_s
            last, quiet_since = start, time.monotonic()
            while time.monotonic() < deadline and time.monotonic() - quiet_since < quiet_s:
                executor.spin_once(timeout_sec=0.05)
                if self.writer.message_count != last:
                    last, quiet_since = self.writer.message_count, time.monotonic()
        finally:
            executor.remove_node(self)
            executor.shutdown()
        return int(self.writer.message_count - start)

    def close(self) -> None:
        """Take the backlog, then finalize the bag (summary, metadata.yaml) with the recording report."""
        try:
            taken = self.drain()
        except Exception as exc:  # noqa: BLE001 - the context may be shut down already: close the bag anyway
            self.get_logger().warning(f"could not take the backlog before closing: {exc}")
        else:
            if taken:
                self.get_logger().info(f"took {taken} queued message(s) before closing the bag")
        report = {
            "complete_steps": self.complete + 1,
            "anomalies": self.anomalies[:100],
            "anomaly_count": len(self.anomalies),
            "lost": self.lost,
            "first_step": self.first_step,
        }
        self.writer.set_metadata({"recording_report": json.dumps(report)})
        self.writer.close()
        self.get_logger().info(
            f"bag closed: {self.writer.message_count} messages, {self.complete + 1} complete steps, "
            f"{len(self.anomalies)} anomalies")


main = main_for(RecorderNode)


if __name__ == "__main__":
    main()

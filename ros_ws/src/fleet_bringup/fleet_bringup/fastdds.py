"""The Fast DDS profiles of a run: one file, ``<run>/fastdds_profile.xml``, read by every process.

QoS policies stay those of ``fleet_ros.qos`` (rmw_fastrtps applies them over a
default profile); a profile only tunes how the reliable protocol runs.

Same host (the default). A reliable writer attaches a HEARTBEAT to a DATA
("piggyback") whenever its history is full, and every reader answers a
HEARTBEAT with an ACKNACK. The fleet's writers keep the last STEP_DEPTH
samples for late joiners, so after STEP_DEPTH steps their history is always
full: from then on every sample costs a HEARTBEAT and an ACKNACK per reader
on top of the DATA (measured, process per node: Fast DDS's receive and event
threads took 2.7 ms of the 7.6 ms of CPU per step, 1.6 ms with this
profile; ``benchmarks/bench_distributed.py``). The profile turns the piggyback off and
sends the periodic heartbeat every 100 ms instead of every 3 s, so a sample
the shared-memory transport drops is still repaired within 0.1 s.

Across hosts (``--hosts``, lossy links): heartbeats every 20 ms and no NACK
response delay, so a lost packet is repaired within tens of milliseconds
(the default 3 s would make nearly every lockstep step wait for a repair),
and no heartbeat piggyback either: with it, every DATA of a full history
carried a HEARTBEAT that every reader answered with an ACKNACK, which
doubled the packets on a follower's link. On a 1000 kbit/s link (free-running
paper example, 5 % loss) that filled the link, the queue dropped packets,
the repairs of those filled it further, and the controllers' inputs reached
1.1 s of age (the writers' 100-sample history, then GAPs); without the
piggyback the same run keeps them at 2 ms (p50) / 50 ms (p99), also beside a
busy core (tests/test_multihost.py measures it). Each participant announces
itself (SPDP, about 470 bytes to every peer and to the multicast group)
every 5 s instead of every 3 s, with the default 20 s lease: on a 32 kbit/s
link the 3 s announcements of five peers took about 7.6 kbit/s (tcpdump in a
vessel's namespace), a quarter of the link.

Same-host runs: a profile the user names in FASTRTPS_DEFAULT_PROFILES_FILE
(the variable Fast DDS 2.x, in the Jazzy wheels, reads) or
FASTDDS_DEFAULT_PROFILES_FILE (3.x) wins, and the run uses theirs. ``--hosts``
runs always use the lossy-link profile (their links need it). Fast DDS reads
its profiles once per process, so a process that runs several runs (a
benchmark) keeps the first run's profile for its own participant.
"""

from __future__ import annotations

from collections.abc import Mapping, MutableMapping
from pathlib import Path

PROFILE_NAME = "fastdds_profile.xml"
#: Fast DDS 2.x (the Jazzy wheels) reads FASTRTPS_..., 3.x FASTDDS_...
PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def _profile(*elements: str) -> str:
    """A Fast DDS XML profiles file holding ``elements`` (participant / data_writer / data_reader profiles)."""
    body = "".join(elements)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com">
  <profiles>
{body}  </profiles>
</dds>
"""


SAME_HOST_PROFILE = _profile("""\
    <data_writer profile_name="fleet_same_host_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
      <qos>
        <disable_heartbeat_piggyback>true</disable_heartbeat_piggyback>
      </qos>
    </data_writer>
""")

LOSSY_LINK_PROFILE = _profile("""\
    <participant profile_name="fleet_lossy_link_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>20</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>5</sec><nanosec>0</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="fleet_lossy_link_writer" is_default_profile="true">
      <times>
        <initialHeartbeatDelay><sec>0</sec><nanosec>5000000</nanosec></initialHeartbeatDelay>
        <heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      </times>
      <qos>
        <disable_heartbeat_piggyback>true</disable_heartbeat_piggyback>
      </qos>
    </data_writer>
""", """\
    <data_reader profile_name="fleet_lossy_link_reader" is_default_profile="true">
      <times>
        <initialAcknackDelay><sec>0</sec><nanosec>5000000</nanosec></initialAcknackDelay>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
    </data_reader>
""")


def user_profile(env: Mapping[str, str]) -> str | None:
    """The profile file the user named, if any."""
    return next((env[k] for k in PROFILE_ENV if env.get(k)), None)


def write_profile(run_dir: Path, text: str) -> Path:
    """Write ``text`` as the run's profile (replacing the one prepare_run wrote)."""
    path = run_dir / PROFILE_NAME
    path.write_text(text, encoding="utf-8")
    return path


def use_profile(env: MutableMapping[str, str], run_dir: Path) -> None:
    """Point ``env`` at the run's profile, unless it names a profile of the user's already."""
    path = run_dir / PROFILE_NAME
    if user_profile(env) is None and path.is_file():
        for k in PROFILE_ENV:
            env[k] = str(path)

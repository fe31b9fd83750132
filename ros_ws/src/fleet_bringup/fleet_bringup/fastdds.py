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

Narrow links (free-running with best-effort data, ``--communication lean``:
:data:`NARROW_LINKS`). What filled a 64 kbit/s vessel link in the per-host
run of tests/test_host_bringup.py (captured on the wire,
benchmarks/bench_link_traffic.py) were these two settings, not the fleet's
data. (1) The 20 ms heartbeat: a reliable writer whose reader has not
acknowledged sends a HEARTBEAT every period and answers each ACKNACK with
the missing DATA at once. Once a queue dropped a packet of the 1 Hz
/diagnostics, its writer on boat_1 and the shore's reader exchanged 19
HEARTBEATs (26 kbit/s: Fast DDS adds a 60-byte statistics submessage to every
datagram) and 19 ACKNACKs (26 kbit/s) a second for the rest of the run, half
of what the link carried each way, and the link ran full in 8 of 12 s. (2)
The announcements: each of the run's 15 participants sends its 514-byte
SPDP to every other participant's address and the multicast group: every
5 s boat_1's four participants sent about 58 of them within one second (48
of the 76 kbit/s it sent without a rate limit), a burst the 2.4 kB queue of
the limit mostly drops, with whatever else comes in that second. With
best-effort data only low-rate state crosses a link reliably (the reliable
every-tick streams, state, local q and tau, stay on board), so repairs can
wait 200 ms; announcements every 15 s (lease 60 s), with ten initial ones a
second apart so processes that start up to 10 s apart still find each other
at once (with announcements every 40 s and Fast DDS's five initial ones in
0.5 s, two processes of one host had not matched after 20 s and the start
was refused: a participant that starts after another's initial announcements
hears of it only at its next one). The link then ran full in
at most 1 of 12 s and boat_1 sent 31-34 kbit/s instead of 55.

Same-host runs: a profile the user names in FASTRTPS_DEFAULT_PROFILES_FILE
(the variable Fast DDS 2.x, in the Jazzy wheels, reads) or
FASTDDS_DEFAULT_PROFILES_FILE (3.x) wins, and the run uses theirs. ``--hosts``
runs always use the lossy-link profile (their links need it). Fast DDS reads
its profiles once per process, so a process that runs several runs (a
benchmark) keeps the first run's profile for its own participant.
"""

from __future__ import annotations

from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass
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

@dataclass(frozen=True)
class LinkSettings:
    """How the reliable protocol and the discovery run across hosts (see the module docstring for the figures)."""

    #: the reliable writers' heartbeat period while a reader has not acknowledged everything [ms]
    heartbeat_ms: int
    #: every participant announces itself (SPDP) this often [s]; it is forgotten after ``lease_s`` unheard
    announce_s: int
    lease_s: int
    #: announcements right after a participant starts: (count, period [s]); None: Fast DDS's 5 x 0.1 s
    initial: tuple[int, int] | None = None


#: reliable data (lockstep, or free-running with the paper's communication): a lost sample repaired within tens
#: of milliseconds; the announcements every 5 s
FAST_REPAIRS = LinkSettings(heartbeat_ms=20, announce_s=5, lease_s=20)
#: free-running with best-effort data (``--communication lean``, the policy for narrow links): only low-rate
#: state crosses a link reliably (/diagnostics, /fleet/clock/<host>, /fleet/start, /fleet/stop, ...; state and
#: tau, reliable every tick, stay on board, where only an overflowing receive buffer loses one), repaired every
#: 200 ms; the announcements every 15 s (lease 60 s), and for the first 10 s of a participant every second, so
#: processes that start up to 10 s apart find each other at once (Fast DDS does not answer a new participant's
#: announcement: a later one hears an earlier one only at its next announcement)
NARROW_LINKS = LinkSettings(heartbeat_ms=200, announce_s=15, lease_s=60, initial=(10, 1))


def lossy_link_profile(s: LinkSettings) -> str:
    """The profile across hosts with the settings ``s``."""
    initial = ("" if s.initial is None else
               f"\n            <initialAnnouncements><count>{s.initial[0]}</count><period><sec>{s.initial[1]}</sec>"
               "<nanosec>0</nanosec></period></initialAnnouncements>")
    return _profile(f"""\
    <participant profile_name="fleet_lossy_link_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>{s.lease_s}</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>{s.announce_s}</sec><nanosec>0</nanosec></leaseAnnouncement>{initial}
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="fleet_lossy_link_writer" is_default_profile="true">
      <times>
        <initialHeartbeatDelay><sec>0</sec><nanosec>5000000</nanosec></initialHeartbeatDelay>
        <heartbeatPeriod><sec>0</sec><nanosec>{s.heartbeat_ms * 1_000_000}</nanosec></heartbeatPeriod>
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


LOSSY_LINK_PROFILE = lossy_link_profile(FAST_REPAIRS)
BEST_EFFORT_LINK_PROFILE = lossy_link_profile(NARROW_LINKS)


def link_profile(mode: str, reliability: str) -> str:
    """The profile of a run across hosts: NARROW_LINKS when it runs free with best-effort data."""
    return BEST_EFFORT_LINK_PROFILE if mode == "free" and reliability == "best_effort" else LOSSY_LINK_PROFILE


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

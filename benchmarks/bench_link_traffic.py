"""What crosses the links of a per-host run, by kind of RTPS traffic and by second (captured on the wire).

The run of tests/test_host_bringup.py (the paper example on its emulated hosts, free-running, ``--communication
lean``, each host started by its own ``run --host``; 5 % loss and 64 kbit/s on every vessel link from
/fleet/start on, ``--links none``: unconstrained). A capture (an AF_PACKET socket on every port of the switch's
network namespace: no tcpdump here) sees each frame a host sent after its own rate limit ("sent") and each frame
the switch forwards towards a host before that host's limit ("offered": unicast to it, and the multicast the
bridge floods). Each frame's RTPS submessages are classified: the participant announcements (SPDP), the endpoint
discovery (SEDP), and per topic its DATA, HEARTBEAT, ACKNACK and GAP (the topic of a writer from the SEDP data
seen in the capture); Fast DDS's 60-byte statistics submessage and the INFO_* headers are counted with the
frame's other submessages, the frame's bytes shared among them by their sizes.

Printed per vessel host over fleet time [0, duration): the mean kbit/s per kind, sent and offered, and how many
one-second bins its link ran at >= 56 kbit/s each way (what one run measures: a link at its rate drops at the
queue whatever comes next).

    python benchmarks/bench_link_traffic.py                        # the run's profile (NARROW_LINKS under lean)
    python benchmarks/bench_link_traffic.py --profile fast-repairs # before: 20 ms heartbeats, SPDP every 5 s
    python benchmarks/bench_link_traffic.py --links loss           # 5 % loss, no rate limit: what is offered

Needs root (network namespaces); run it under the machine's ROS-test lock.
"""

from __future__ import annotations

import argparse
import json
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "benchmarks")]

from benchlib import add_domain_argument, hold_domain  # noqa: E402

_SUBMESSAGES = {0x01: "PAD", 0x06: "ACKNACK", 0x07: "HEARTBEAT", 0x08: "GAP", 0x09: "INFO_TS", 0x0c: "INFO_SRC",
                0x0e: "INFO_DST", 0x12: "NACK_FRAG", 0x13: "HEARTBEAT_FRAG", 0x15: "DATA", 0x16: "DATA_FRAG",
                0x80: "STATISTICS"}
#: submessages that only frame the others: their bytes go with the frame's other submessages
_FRAMING = {"PAD", "INFO_TS", "INFO_SRC", "INFO_DST", "STATISTICS"}
_BUILTIN = {"000100c2": "SPDP", "000100c7": "SPDP", "000003c2": "SEDP", "000003c7": "SEDP", "000004c2": "SEDP",
            "000004c7": "SEDP", "000200c2": "WLP", "000200c7": "WLP"}
_SEDP_WRITERS = ("000003c2", "000004c2")
#: a link this busy in a second (of 64 kbit/s) ran at its rate: its queue dropped what came next
FULL_KBIT = 56.0


def _sedp_topic(body: bytes, little: bool, flags: int) -> tuple[str, str] | None:
    """(endpoint GUID, topic name) from an SEDP DATA submessage's parameter list, if it holds both."""
    off = 4 + struct.unpack_from("<H" if little else ">H", body, 2)[0]
    if flags & 0x02:  # inline QoS first: skip it
        while off + 4 <= len(body):
            pid, ln = struct.unpack_from("<HH" if little else ">HH", body, off)
            off += 4 + ln
            if pid == 1:
                break
    if off + 4 > len(body):
        return None
    le = struct.unpack_from(">H", body, off)[0] in (0x0001, 0x0003)
    fmt = "<HH" if le else ">HH"
    off += 4
    found: dict[int, bytes] = {}
    while off + 4 <= len(body):
        pid, ln = struct.unpack_from(fmt, body, off)
        off += 4
        if pid == 1:
            break
        found.setdefault(pid, body[off:off + ln])
        off += ln
    guid, name = found.get(0x005a), found.get(0x0005)
    if guid is None or name is None or len(name) < 5:
        return None
    n = struct.unpack_from("<I" if le else ">I", name, 0)[0]
    return guid.hex(), name[4:4 + n - 1].decode(errors="replace")


def parse_rtps(payload: bytes) -> tuple[list[tuple[str, str, int]], list[tuple[str, str]]]:
    """The submessages of one RTPS message as (kind, writer GUID or "", bytes), and the SEDP (GUID, topic)s."""
    if len(payload) < 20 or payload[:4] != b"RTPS":
        return [], []
    prefix = payload[8:20].hex()
    dst = "?" * 24
    off = 20
    subs: list[tuple[str, str, int]] = []
    topics: list[tuple[str, str]] = []
    while off + 4 <= len(payload):
        sid, flags = payload[off], payload[off + 1]
        little = bool(flags & 1)
        ln = struct.unpack_from("<H" if little else ">H", payload, off + 2)[0]
        body = payload[off + 4:off + 4 + ln] if ln else payload[off + 4:]
        kind = _SUBMESSAGES.get(sid, f"0x{sid:02x}")
        writer = ""
        if sid == 0x0e and len(body) >= 12:
            dst = body[:12].hex()
        elif sid in (0x15, 0x16) and len(body) >= 12:
            writer = prefix + body[8:12].hex()
            if sid == 0x15 and body[8:12].hex() in _SEDP_WRITERS:
                try:
                    found = _sedp_topic(body, little, flags)
                except struct.error:
                    found = None
                if found is not None:
                    topics.append(found)
        elif sid in (0x07, 0x08, 0x13) and len(body) >= 8:
            writer = prefix + body[4:8].hex()  # the writer sends these
        elif sid in (0x06, 0x12) and len(body) >= 8:
            writer = dst + body[4:8].hex()  # a reader sends these to the writer
        subs.append((kind, writer, 4 + len(body)))
        if ln == 0:
            break
        off += 4 + ln
    return subs, topics


def capture(out_path: str, interfaces: list[str]) -> int:
    """Write one JSON line per frame seen on ``interfaces`` until SIGTERM (run inside the switch's namespace)."""
    socks: dict[int, tuple[socket.socket, str]] = {}
    for iface in interfaces:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))
        s.bind((iface, 0))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        socks[s.fileno()] = (s, iface)
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("capturing", flush=True)
    with open(out_path, "w", encoding="utf-8") as out:
        while not stop:
            try:
                ready, _, _ = select.select(list(socks), [], [], 0.2)
            except InterruptedError:
                continue
            for fd in ready:
                s, iface = socks[fd]
                data, addr = s.recvfrom(65535)
                rec: dict[str, Any] = {"t": time.time(), "if": iface, "out": addr[2] == socket.PACKET_OUTGOING,
                                       "len": len(data)}
                if len(data) >= 34 and data[12:14] == b"\x08\x00":
                    rec["dst"] = socket.inet_ntoa(data[30:34])
                    ihl = (data[14] & 0x0f) * 4
                    if data[23] == 17 and struct.unpack_from(">H", data, 20)[0] & 0x1fff == 0:
                        subs, topics = parse_rtps(data[14 + ihl + 8:])
                        rec["subs"] = subs
                        for guid, topic in topics:
                            out.write(json.dumps({"guid": guid, "topic": topic}) + "\n")
                out.write(json.dumps(rec) + "\n")
    return 0


def classify(kind: str, writer: str, topics: dict[str, str]) -> str:
    """A submessage's class: SPDP / SEDP / WLP with its kind, or the writer's topic with it."""
    builtin = _BUILTIN.get(writer[24:])
    if builtin is not None:
        return f"{builtin} {kind}"
    return f"{topics.get(writer, 'unknown writer')} {kind}" if writer else kind


def report(capture_file: Path, ports: dict[str, tuple[str, str]], t0: float, duration: float) -> None:
    """Print each vessel host's sent and offered kbit/s per class over fleet time [0, duration)."""
    topics: dict[str, str] = {}
    frames = []
    for line in capture_file.read_text(encoding="utf-8").splitlines():
        rec = json.loads(line)
        if "guid" in rec:
            topics[rec["guid"]] = rec["topic"]
        elif 0.0 <= rec["t"] - t0 < duration:
            frames.append(rec)
    host_of_port = {port: h for h, (port, _) in ports.items()}
    sent: dict[str, Counter[str]] = defaultdict(Counter)
    offered: dict[str, Counter[str]] = defaultdict(Counter)
    seconds: dict[tuple[str, str, int], float] = defaultdict(float)
    for rec in frames:
        host = host_of_port[rec["if"]]
        b = int(rec["t"] - t0)
        seconds[(host, "rx" if rec["out"] else "tx", b)] += rec["len"] * 8 / 1000
        if rec["out"]:
            continue  # what the switch forwarded to a host: its sender's port saw it before the limit
        subs = [s for s in rec.get("subs", []) if s[0] not in _FRAMING] or [("not RTPS", "", rec["len"])]
        total = sum(s[2] for s in subs)
        multicast = rec.get("dst", "").startswith(("224.", "239."))
        for kind, writer, n in subs:
            name = classify(kind, writer, topics) + (" (multicast)" if multicast else "")
            share = rec["len"] * n / total
            sent[host][name] += share
            for other, (_, address) in ports.items():
                if other != host and (multicast or rec.get("dst") == address):
                    offered[other][f"{name} from {host}"] += share
    for host in ports:
        if host == "shore":
            continue
        full = {d: sum(1 for b in range(int(duration)) if seconds[(host, d, b)] >= FULL_KBIT) for d in ("tx", "rx")}
        print(f"\n{host}: over fleet time [0, {duration:g}) s its link ran at >= {FULL_KBIT:g} kbit/s in {full['tx']} "
              f"of {int(duration)} one-second bins sending, {full['rx']} receiving")
        for title, counts in (("sent (after its rate limit)", sent[host]), ("offered to it (before its limit)",
                                                                           offered[host])):
            print(f"  {title}: {sum(counts.values()) * 8 / duration / 1000:.1f} kbit/s")
            for name, nbytes in counts.most_common(8):
                print(f"    {nbytes * 8 / duration / 1000:6.1f} kbit/s  {name}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--links", choices=("lossy", "loss", "none"), default="lossy",
                   help="lossy: 5 %% loss and 64 kbit/s on every vessel link; loss: the loss only; none")
    p.add_argument("--profile", choices=("run", "fast-repairs"), default="run",
                   help="run: the profile the run directory holds; fast-repairs: fleet_bringup.fastdds.FAST_REPAIRS")
    p.add_argument("--duration", type=float, default=12.0)
    p.add_argument("--capture", nargs="+", metavar=("OUT", "IFACE"), help=argparse.SUPPRESS)
    add_domain_argument(p)
    args = p.parse_args()
    if args.capture:
        return capture(args.capture[0], args.capture[1:])
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs
    import test_host_bringup as hb  # type: ignore[import-not-found]  # tests/ on sys.path above

    from fleet_bringup.fastdds import LOSSY_LINK_PROFILE, PROFILE_NAME

    if args.links == "loss":
        hb.LINK_FAULTS = tuple(f for f in hb.LINK_FAULTS if f.startswith("loss"))
    with tempfile.TemporaryDirectory(prefix="bench_link_traffic_") as tmp:
        where = Path(tmp)
        prepared = where / "prepared"
        out = hb._prepare(where, prepared, "--duration", f"{args.duration:g}", "--communication", "lean",
                          domain=args.domain)
        if out.returncode != 0:
            print(f"prepare failed:\n{out.stderr}")
            return 1
        if args.profile == "fast-repairs":
            (prepared / PROFILE_NAME).write_text(LOSSY_LINK_PROFILE, encoding="utf-8")
        with hb.emulated_hosts() as net:
            ports = {h.name: (h.switch_port, h.address) for h in net.hosts.values()}
            sniffer = subprocess.Popen([*net.switch_prefix(), sys.executable, __file__, "--capture",
                                        str(where / "capture.jsonl"), *(port for port, _ in ports.values())],
                                       stdout=subprocess.PIPE, text=True)
            try:
                assert sniffer.stdout is not None and sniffer.stdout.readline().strip() == "capturing"
                run = hb.run_hosts(net, prepared, where, links=args.links != "none",
                                   timeout=args.duration + 240)
            finally:
                sniffer.send_signal(signal.SIGTERM)
                sniffer.wait(timeout=30)
        print(f"{args.duration:g} s, links {args.links}, profile {args.profile}; exit status per host {run.status}")
        for line in run.links:
            print(f"  link {line}")
        m = re.search(r"every node ready: fleet time 0 at system time (\d+) ns", run.logs["shore"])
        if m is None:
            print("the fleet did not start")
            return 1
        report(where / "capture.jsonl", ports, int(m.group(1)) / 1e9, args.duration)
    return 0


if __name__ == "__main__":
    sys.exit(main())

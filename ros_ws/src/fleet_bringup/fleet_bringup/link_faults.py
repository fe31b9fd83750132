"""Link faults of a multi-host run: loss, rate and delay on the hosts' links (nftables, tbf/htb, netem).

They are set once, before any node starts, inside the hosts' namespaces
(fleet_bringup.netns), so deleting the namespaces removes them:

* loss P %: an nftables table ``inet fleet`` in the host's namespace drops
  ``numgen random mod 100 < P`` of the packets leaving and of those arriving
  on its link (each direction: a packet between two lossy hosts crosses two
  links, so its loss is 1 - (1 - P/100)^2);
* rate R kbit/s: a tbf qdisc on both ends of the host's link (the host's
  sending and receiving direction), burst max(R/8 x 20 ms, 1600 B), queue
  bounded at 100 ms (``latency``);
* delay D ms +- J ms: netem on the host's link where the kernel has it
  (:func:`netem_available`); otherwise emulated: the host's processes get
  FLEET_RX_DELAY_MS / FLEET_RX_JITTER_MS and fleet_ros.delay holds each
  received message that long (per subscription, in order). Every report
  says "emulated" then.

A partition (the link down and up again during the run) is timed, so the
fault driver (fleet_bringup.fault_driver) does it.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from fleet_core.faults import Fault, host_environment, link_faults_of

from .netns import HOST_IFACE, FleetNetwork, NetworkError

NFT_TABLE = "fleet"



def netem_available(net: FleetNetwork) -> bool:
    """Does this kernel have the netem qdisc? (tried on the switch's loopback, then removed)."""
    done = net.run_on_switch("tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms", check=False)
    if done.returncode != 0:
        return False
    net.run_on_switch("tc", "qdisc", "del", "dev", "lo", "root", check=False)
    return True


def nft_loss_ruleset(percent: float, exempt: str | None = None) -> str:
    """Drop ``percent`` % each way on the host's link; traffic with ``exempt`` (an address) passes.

    Each chain counts the packets the rule applies to, then those it drops
    (the first rule of a chain only counts): :func:`measure_links` reads both.
    """
    p = int(round(percent))
    rx = f"iifname \"{HOST_IFACE}\" " + (f"ip saddr != {exempt} " if exempt else "")
    tx = f"oifname \"{HOST_IFACE}\" " + (f"ip daddr != {exempt} " if exempt else "")
    return (f"table inet {NFT_TABLE} {{\n"
            f"  chain rx {{ type filter hook input priority 0; policy accept;\n"
            f"    {rx}counter\n    {rx}numgen random mod 100 < {p} counter drop\n  }}\n"
            f"  chain tx {{ type filter hook output priority 0; policy accept;\n"
            f"    {tx}counter\n    {tx}numgen random mod 100 < {p} counter drop\n  }}\n}}\n")


def tbf_args(kbit: float) -> list[str]:
    burst = max(1600, int(kbit * 1000 / 8 * 0.02))
    return ["tbf", "rate", f"{kbit:g}kbit", "burst", str(burst), "latency", "100ms"]


def shaping_commands(dev: str, kbit: float, exempt: str | None, direction: str) -> list[list[str]]:
    """tc commands limiting ``dev`` to ``kbit``; packets whose ``direction`` (dst/src) address is ``exempt`` pass.

    Without an exemption: one tbf. With one: htb (this kernel has no prio
    qdisc), an unlimited class for the exempt traffic and a class at the
    rate with a short packet queue (about 100 ms at the rate, as tbf's
    latency). The order matters on a running fleet: until the last command
    (the catch-all filter) every packet takes the unlimited class, so the
    limit comes on at one instant and never applies to the exempt traffic.
    (With "default" pointing at the limited class, the recorder's traffic
    crossed it in the moment before its filter existed: on a busy machine
    that window lasted long enough to congest the links for a second or
    more, the cause of a flaky test.)
    """
    if exempt is None:
        return [["tc", "qdisc", "add", "dev", dev, "root", *tbf_args(kbit)]]
    burst = str(max(1600, int(kbit * 1000 / 8 * 0.02)))
    queue = str(max(5, int(kbit * 1000 / 8 * 0.1 / 200)))  # packets of about 200 B in 100 ms
    return [
        ["tc", "qdisc", "add", "dev", dev, "root", "handle", "1:", "htb", "default", "10"],
        ["tc", "class", "add", "dev", dev, "parent", "1:", "classid", "1:10", "htb", "rate", "10gbit"],
        ["tc", "class", "add", "dev", dev, "parent", "1:", "classid", "1:20", "htb", "rate", f"{kbit:g}kbit",
         "ceil", f"{kbit:g}kbit", "burst", burst, "cburst", burst],
        ["tc", "qdisc", "add", "dev", dev, "parent", "1:20", "pfifo", "limit", queue],
        ["tc", "filter", "add", "dev", dev, "parent", "1:", "protocol", "ip", "prio", "1", "u32", "match", "ip",
         direction, f"{exempt}/32", "flowid", "1:10"],
        ["tc", "filter", "add", "dev", dev, "parent", "1:", "protocol", "all", "prio", "2", "u32", "match", "u32",
         "0", "0", "flowid", "1:20"],
    ]


def run_batches(batches: Sequence[tuple[list[str], str, str]]) -> None:
    """Run (argv prefix, program, stdin) batches at once, one process each, and wait for all.

    Each batch is one namespace's rules (``tc -batch -`` or ``nft -f -``):
    atomic per namespace, and all namespaces together take one process
    start, not one per rule (about fifty on five hosts, which took a second
    on a busy machine while the fleet was already running).
    """
    procs = []
    try:
        for prefix, prog, text in batches:
            argv = [*prefix, *prog.split()]
            procs.append((argv, text, subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                                       stderr=subprocess.PIPE, text=True)))
    except OSError as exc:
        for _, _, p in procs:
            p.kill()
            p.wait()
        raise NetworkError(f"{exc} (Debian packages iproute2, nftables)") from exc
    problems = []
    for argv, text, p in procs:
        try:
            _, err = p.communicate(text, timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            err = "timed out after 30 s"
        if p.returncode:
            problems.append(f"{' '.join(argv)}: {err.strip() or p.returncode}")
    if problems:
        raise NetworkError("; ".join(problems))


@dataclass
class LinkSetup:
    """What apply_link_faults prepared: per-host environment (emulated delay), report lines, and the
    loss and rate rules (``batches``), which the caller sets before the start (lockstep) or at
    fleet time 0 (free-running: discovery and the first exchange happen on good links)."""

    env: dict[str, dict[str, str]] = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)
    emulated_delay: bool = False
    #: (argv prefix of a namespace, program, its stdin): one atomic batch of rules per namespace and program
    batches: list[tuple[list[str], str, str]] = field(default_factory=list)
    #: host -> the loss [%] and rate [kbit/s] set on its link by rules (what :func:`measure_links` reads)
    configured: dict[str, dict[str, float]] = field(default_factory=dict)
    #: time.monotonic() when the rules were set (None: not yet)
    applied_at: float | None = None

    @property
    def pending(self) -> bool:
        return bool(self.batches)

    def add_tc(self, prefix: list[str], commands: Sequence[list[str]]) -> None:
        """Queue tc ``commands`` (argv lists starting with "tc") for the namespace of ``prefix``."""
        lines = "".join(" ".join(cmd[1:]) + "\n" for cmd in commands)
        for i, (p, prog, text) in enumerate(self.batches):
            if p == prefix and prog == "tc -batch -":
                self.batches[i] = (p, prog, text + lines)
                return
        self.batches.append((prefix, "tc -batch -", lines))

    def apply(self) -> None:
        """Set every queued rule: all namespaces at once, each namespace's rules in one batch."""
        batches, self.batches = self.batches, []
        run_batches(batches)
        self.applied_at = time.monotonic()


def apply_link_faults(net: FleetNetwork, faults: Sequence[Fault], *, exempt_host: str | None = None) -> LinkSetup:
    """Prepare loss, rate and delay on every host link that has them (netem delay is set at once;
    loss and rate wait in ``batches``).

    ``exempt_host`` (run.py --unlimited-shore): that host's link gets no
    loss or rate, and the other hosts' traffic to and from it passes theirs:
    the recorder there is a probe, not part of the fleet's network.
    """
    hosts = list(net.hosts)
    per_host = link_faults_of(faults, hosts)
    out = LinkSetup()
    exempt = net.host(exempt_host).address if exempt_host is not None else None
    if exempt_host is not None:
        s0 = per_host[exempt_host]
        s0.pop("loss", None)
        s0.pop("kbit", None)
        out.lines.append(f"{exempt_host}: no loss or rate limit on its link or on the traffic to and from it "
                         "(--unlimited-shore: the recorder is a probe)")
    for host, env in host_environment(faults, hosts).items():  # environment settings of faults (HostSettings)
        out.env.setdefault(host, {}).update(env)
        out.lines.append(f"{host}: " + ", ".join(f"{k}={v}" for k, v in env.items()) + " in its processes' environment")
    has_delay = any("delay_ms" in s for s in per_host.values())
    netem = netem_available(net) if has_delay else False
    for host, s in per_host.items():
        h = net.host(host)
        if s.get("loss"):
            out.batches.append((net.exec_prefix(host), "nft -f -", nft_loss_ruleset(s["loss"], exempt)))
            out.configured.setdefault(host, {})["loss"] = s["loss"]
            out.lines.append(f"{host}: loss {s['loss']:g} % each direction (nftables numgen)"
                             + (f", not on traffic with {exempt_host}" if exempt else ""))
        delay = s.get("delay_ms", 0.0)
        jitter = s.get("jitter_ms", 0.0)
        if "delay_ms" in s and netem:
            args = ["netem", "delay", f"{delay:g}ms"] + ([f"{jitter:g}ms"] if jitter else [])
            if s.get("kbit"):
                args += ["rate", f"{s['kbit']:g}kbit"]
            net.run_on(host, "tc", "qdisc", "add", "dev", HOST_IFACE, "root", *args)
            net.run_on_switch("tc", "qdisc", "add", "dev", h.switch_port, "root", *args)
            out.lines.append(f"{host}: delay {delay:g} ms +- {jitter:g} ms each direction (netem)"
                             + (f", rate {s['kbit']:g} kbit/s (netem)" if s.get("kbit") else ""))
            continue
        if "delay_ms" in s:
            out.emulated_delay = True
            out.env.setdefault(host, {}).update(FLEET_RX_DELAY_MS=f"{delay:g}", FLEET_RX_JITTER_MS=f"{jitter:g}")
            out.lines.append(f"{host}: delay {delay:g} ms +- {jitter:g} ms EMULATED in the receive path "
                             "(no netem in this kernel)")
        if s.get("kbit"):
            out.configured.setdefault(host, {})["kbit"] = s["kbit"]
            out.add_tc(net.exec_prefix(host), shaping_commands(HOST_IFACE, s["kbit"], exempt, "dst"))
            out.add_tc(net.switch_prefix(), shaping_commands(h.switch_port, s["kbit"], exempt, "src"))
            out.lines.append(f"{host}: rate {s['kbit']:g} kbit/s each direction "
                             + (f"(htb; not on traffic with {exempt_host})" if exempt else "(tbf)"))
    return out


def nft_rules(net: FleetNetwork, host: str) -> str:
    """The host's nftables ruleset as text (for tests and diagnostics)."""
    return net.run_on(host, "nft", "list", "ruleset", check=False).stdout


# --- what the links did ----------------------------------------------------------------------------------

#: The directions of a host's link: "tx" leaves the host, "rx" arrives at it.
DIRECTIONS = ("tx", "rx")


@dataclass(frozen=True)
class LinkCounts:
    """What one host's link did while its rules were set, read from the kernel at the end of the run.

    ``lossy[d]`` = (packets the loss rule applied to, packets it dropped);
    ``shaped[d]`` = (bytes, packets, queue drops) through the rate limit. Both
    exclude the exempt shore traffic, as the rules do.
    """

    host: str
    seconds: float
    loss_percent: float | None = None
    kbit: float | None = None
    lossy: dict[str, tuple[int, int]] = field(default_factory=dict)
    shaped: dict[str, tuple[int, int, int]] = field(default_factory=dict)

    def measured_loss(self, direction: str) -> float | None:
        seen, dropped = self.lossy.get(direction, (0, 0))
        return 100.0 * dropped / seen if seen else None

    def carried_kbit(self, direction: str) -> float | None:
        if direction not in self.shaped or self.seconds <= 0:
            return None
        return self.shaped[direction][0] * 8 / self.seconds / 1000

    def lines(self) -> list[str]:
        """The measured effect beside the configured fault, one line per fault."""
        out = []
        if self.loss_percent is not None:
            parts = []
            for d in DIRECTIONS:
                m = self.measured_loss(d)
                seen, dropped = self.lossy.get(d, (0, 0))
                parts.append(f"{d} {m:.1f} % ({dropped} of {seen} packets)" if m is not None else f"{d} no packets")
            out.append(f"{self.host}: loss configured {self.loss_percent:g} %, measured " + ", ".join(parts))
        if self.kbit is not None:
            parts = []
            for d in DIRECTIONS:
                c = self.carried_kbit(d)
                if c is None:
                    parts.append(f"{d} not read")
                    continue
                _, packets, drops = self.shaped[d]
                parts.append(f"{d} {c:.0f} kbit/s ({packets} packets, {drops} queue drops)")
            out.append(f"{self.host}: rate limit {self.kbit:g} kbit/s, carried over {self.seconds:.1f} s "
                       + ", ".join(parts))
        return out

    def values(self) -> dict[str, str]:
        """Flat key/value strings (the bag's /fleet/links message, the run's JSON)."""
        v: dict[str, str] = {"host": self.host, "seconds": f"{self.seconds:.3f}"}
        if self.loss_percent is not None:
            v["loss.configured_percent"] = f"{self.loss_percent:g}"
            for d, (seen, dropped) in self.lossy.items():
                v[f"loss.{d}.packets"], v[f"loss.{d}.dropped"] = str(seen), str(dropped)
        if self.kbit is not None:
            v["rate.configured_kbit"] = f"{self.kbit:g}"
            for d, (nbytes, packets, drops) in self.shaped.items():
                v[f"rate.{d}.bytes"], v[f"rate.{d}.packets"], v[f"rate.{d}.queue_drops"] = (
                    str(nbytes), str(packets), str(drops))
        return v


def _nft_counters(doc: dict[str, object]) -> dict[str, tuple[int, int]]:
    """Chain -> (packets counted by its first rule, packets dropped by its drop rule), from ``nft -j``."""
    seen: dict[str, int] = {}
    dropped: dict[str, int] = {}
    for item in doc.get("nftables", []):  # type: ignore[attr-defined]
        rule = item.get("rule") if isinstance(item, dict) else None
        if not rule:
            continue
        expr = rule.get("expr", [])
        counter = next((e["counter"] for e in expr if isinstance(e, dict) and "counter" in e), None)
        if counter is None:
            continue
        chain = rule.get("chain")
        if any(isinstance(e, dict) and "drop" in e for e in expr):
            dropped[chain] = int(counter["packets"])
        else:
            seen[chain] = int(counter["packets"])
    return {c: (seen.get(c, 0), dropped.get(c, 0)) for c in ("rx", "tx") if c in seen or c in dropped}


def _shaped_counts(doc: list[dict[str, object]]) -> tuple[int, int, int] | None:
    """(bytes, packets, drops) of the rate-limited queue, from ``tc -s -j qdisc show``: the leaf of the
    limited htb class, or the root tbf."""
    for q in doc:
        if q.get("parent") == "1:20" or (q.get("kind") == "tbf" and q.get("root")):
            return int(q["bytes"]), int(q["packets"]), int(q["drops"])  # type: ignore[call-overload]
    return None


def measure_links(net: FleetNetwork, setup: LinkSetup) -> tuple[list[LinkCounts], list[str]]:
    """Read every rule's counters (nftables, tc) while the namespaces still exist; (counts, problems)."""
    if setup.applied_at is None:
        return [], []
    seconds = time.monotonic() - setup.applied_at
    out: list[LinkCounts] = []
    problems: list[str] = []
    for host, conf in setup.configured.items():
        lossy: dict[str, tuple[int, int]] = {}
        shaped: dict[str, tuple[int, int, int]] = {}
        try:
            if "loss" in conf:
                done = net.run_on(host, "nft", "-j", "list", "table", "inet", NFT_TABLE)
                lossy = _nft_counters(json.loads(done.stdout))
            if "kbit" in conf:
                # the host's end of the wire limits what it sends, the switch's end what it receives
                for d, done in (("tx", net.run_on(host, "tc", "-s", "-j", "qdisc", "show", "dev", HOST_IFACE)),
                                ("rx", net.run_on_switch("tc", "-s", "-j", "qdisc", "show", "dev",
                                                         net.host(host).switch_port))):
                    counts = _shaped_counts(json.loads(done.stdout))
                    if counts is not None:
                        shaped[d] = counts
        except (NetworkError, ValueError, KeyError, TypeError) as exc:
            problems.append(f"reading the counters of {host}'s link: {exc}")
        out.append(LinkCounts(host, seconds, conf.get("loss"), conf.get("kbit"), lossy, shaped))
    return out, problems

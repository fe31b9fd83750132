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

import functools
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from fleet_core.faults import Fault, link_faults_of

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
    """Drop ``percent`` % each way on the host's link; traffic with ``exempt`` (an address) passes."""
    p = int(round(percent))
    rx = f"ip saddr != {exempt} " if exempt else ""
    tx = f"ip daddr != {exempt} " if exempt else ""
    return (f"table inet {NFT_TABLE} {{\n"
            f"  chain rx {{ type filter hook input priority 0; policy accept;\n"
            f"    iifname \"{HOST_IFACE}\" {rx}numgen random mod 100 < {p} drop\n  }}\n"
            f"  chain tx {{ type filter hook output priority 0; policy accept;\n"
            f"    oifname \"{HOST_IFACE}\" {tx}numgen random mod 100 < {p} drop\n  }}\n}}\n")


def tbf_args(kbit: float) -> list[str]:
    burst = max(1600, int(kbit * 1000 / 8 * 0.02))
    return ["tbf", "rate", f"{kbit:g}kbit", "burst", str(burst), "latency", "100ms"]


def shaping_commands(dev: str, kbit: float, exempt: str | None, direction: str) -> list[list[str]]:
    """tc commands limiting ``dev`` to ``kbit``; packets whose ``direction`` (dst/src) address is ``exempt`` pass.

    Without an exemption: one tbf. With one: htb (this kernel has no prio
    qdisc), an unlimited class for the exempt traffic and a class at the
    rate with a short packet queue (about 100 ms at the rate, as tbf's latency).
    """
    if exempt is None:
        return [["tc", "qdisc", "add", "dev", dev, "root", *tbf_args(kbit)]]
    burst = str(max(1600, int(kbit * 1000 / 8 * 0.02)))
    queue = str(max(5, int(kbit * 1000 / 8 * 0.1 / 200)))  # packets of about 200 B in 100 ms
    return [
        ["tc", "qdisc", "add", "dev", dev, "root", "handle", "1:", "htb", "default", "20"],
        ["tc", "class", "add", "dev", dev, "parent", "1:", "classid", "1:10", "htb", "rate", "10gbit"],
        ["tc", "class", "add", "dev", dev, "parent", "1:", "classid", "1:20", "htb", "rate", f"{kbit:g}kbit",
         "ceil", f"{kbit:g}kbit", "burst", burst, "cburst", burst],
        ["tc", "qdisc", "add", "dev", dev, "parent", "1:20", "pfifo", "limit", queue],
        ["tc", "filter", "add", "dev", dev, "parent", "1:", "protocol", "ip", "prio", "1", "u32", "match", "ip",
         direction, f"{exempt}/32", "flowid", "1:10"],
    ]


@dataclass
class LinkSetup:
    """What apply_link_faults prepared: per-host environment (emulated delay), report lines, and the
    loss and rate commands (``actions``), which the caller runs before the start (lockstep) or at
    fleet time 0 (free-running: discovery and the first exchange happen on good links)."""

    env: dict[str, dict[str, str]] = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)
    emulated_delay: bool = False
    actions: list[Callable[[], Any]] = field(default_factory=list)

    def apply(self) -> None:
        actions, self.actions = self.actions, []
        for action in actions:
            action()


def apply_link_faults(net: FleetNetwork, faults: Sequence[Fault], *, exempt_host: str | None = None) -> LinkSetup:
    """Prepare loss, rate and delay on every host link that has them (netem delay is set at once;
    loss and rate wait in ``actions``).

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
    has_delay = any("delay_ms" in s for s in per_host.values())
    netem = netem_available(net) if has_delay else False
    for host, s in per_host.items():
        h = net.host(host)
        if s.get("loss"):
            out.actions.append(functools.partial(_nft, net, host, nft_loss_ruleset(s["loss"], exempt)))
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
            out.env[host] = {"FLEET_RX_DELAY_MS": f"{delay:g}", "FLEET_RX_JITTER_MS": f"{jitter:g}"}
            out.lines.append(f"{host}: delay {delay:g} ms +- {jitter:g} ms EMULATED in the receive path "
                             "(no netem in this kernel)")
        if s.get("kbit"):
            for cmd in shaping_commands(HOST_IFACE, s["kbit"], exempt, "dst"):
                out.actions.append(functools.partial(net.run_on, host, *cmd))
            for cmd in shaping_commands(h.switch_port, s["kbit"], exempt, "src"):
                out.actions.append(functools.partial(net.run_on_switch, *cmd))
            out.lines.append(f"{host}: rate {s['kbit']:g} kbit/s each direction "
                             + (f"(htb; not on traffic with {exempt_host})" if exempt else "(tbf)"))
    return out


def _nft(net: FleetNetwork, host: str, ruleset: str) -> None:
    cmd = [*net.exec_prefix(host), "nft", "-f", "-"]
    try:
        done = subprocess.run(cmd, input=ruleset, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetworkError(f"nft on {host}: {exc} (Debian package nftables)") from exc
    if done.returncode != 0:
        raise NetworkError(f"nft on {host}: {done.stderr.strip()}")


def nft_rules(net: FleetNetwork, host: str) -> str:
    """The host's nftables ruleset as text (for tests and diagnostics)."""
    return net.run_on(host, "nft", "list", "ruleset", check=False).stdout

"""Faults applied to a live run: bad links (nftables, tbf, netem or emulated delay) and process faults.

Link faults are set once, before any node starts, inside the hosts'
namespaces (fleet_bringup.netns), so deleting the namespaces removes them:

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

Process and window faults are driven by :class:`FaultDriver`, the
supervisor's per-turn hook. A kill in lockstep is cut between two steps:
the lockstep is held before step k = ceil(at / T) (at least 1) until every
node has finished step k - 1, the recorder holds all of it and the resume
values are in, then the node's process gets SIGKILL. With ``--respawn`` a controller or quantizer
is started again at once, resumed from its last published values:

* controller: ``initial.step`` = k, ``initial.thetahat`` = thetahat_(k-1) +
  T thetahat_dot_(k-1) from its ``thetahat`` message of step k - 1 (position[0],
  position[1]): exactly the value the dead process would have used;
* quantizer: ``initial_sample`` = k + 1 and ``initial_memory`` = the level
  codes of its last output q(eta), q(vbar) at t_k
  (StateQuantizer.memory_for): the hysteresis memory is its output level.

So a lockstep run with a kill and a respawn stays bit-identical to the
in-process simulator. A partition takes the host's link down (both ends)
and up again; the leader's silence is SIGSTOP / SIGCONT of its process.
"""

from __future__ import annotations

import functools
import math
import os
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from fleet_core.faults import ALL_HOSTS, Fault, link_faults_of
from fleet_core.params import quantizer_from_parameters, quantizer_parameters
from fleet_ros.topics import CONTROLLER_NODE, LEADER_NODE, QUANTIZER_NODE

from .netns import HOST_IFACE, FleetNetwork, NetworkError
from .rundir import RunPlan, _write_params

RESPAWNABLE = (CONTROLLER_NODE, QUANTIZER_NODE)
NFT_TABLE = "fleet"


class FaultPlanError(ValueError):
    """Faults that do not fit the run (unknown host or node, a kill that cannot be resumed)."""


# --- links ------------------------------------------------------------------------------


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
    import subprocess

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


# --- planning ---------------------------------------------------------------------------


def check_faults(faults: Sequence[Fault], plan: RunPlan, children: Sequence[Any], *, hosts: Sequence[str] | None,
                 respawn: bool) -> list[str]:
    """Problems of ``faults`` for this run (empty: they fit); checked before anything starts."""
    problems = []
    fqns = {n.fqn for n in plan.nodes}
    for f in faults:
        if f.kind in ("loss", "rate", "delay", "partition"):
            if hosts is None:
                problems.append(f"fault '{f.describe()}' needs --hosts (links exist only between emulated hosts)")
            elif f.host != ALL_HOSTS and f.host not in hosts:
                problems.append(f"fault '{f.describe()}': no host {f.host!r} (hosts: {', '.join(hosts)})")
            elif f.kind == "partition" and f.host == ALL_HOSTS:
                problems.append(f"fault '{f.describe()}': a partition names one host")
        if f.kind == "kill":
            if f.node not in fqns:
                problems.append(f"fault '{f.describe()}': no node {f.node} in this run")
                continue
            child = child_of(children, f.node)
            name = f.node.rsplit("/", 1)[-1]
            if respawn and name not in RESPAWNABLE:
                problems.append(f"fault '{f.describe()}': --respawn resumes only controller and quantizer nodes")
            if respawn and child is not None and len(child.nodes) > 1:
                problems.append(f"fault '{f.describe()}': the node shares process {child.name} with others; "
                                "use --group node to kill and respawn it alone")
        if f.kind == "leader_silent":
            child = child_of(children, f"/leader/{LEADER_NODE}")
            if child is None or len(child.nodes) > 1:
                problems.append(f"fault '{f.describe()}': the leader must have its own process (--group node "
                                "or vessel)")
    return problems


def child_of(children: Sequence[Any], fqn: str) -> Any:
    for c in children:
        if any(n.fqn == fqn for n in c.nodes):
            return c
    return None


def record_in_metadata(plan: RunPlan, entries: Mapping[str, str]) -> None:
    """Add key=value entries to the recorder's bag metadata (its params file; before it starts)."""
    rec = next((n for n in plan.nodes if n.executable == "recorder"), None)
    if rec is None:
        return
    path = plan.run_dir / rec.params_file
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    params = doc[rec.fqn]["ros__parameters"]
    params["metadata"] = [*params.get("metadata", []), *(f"{k}={v}" for k, v in entries.items())]
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")


# --- the driver --------------------------------------------------------------------------


@dataclass
class _Window:
    fault: Fault
    ends_wall: float | None = None  # set when started
    done: bool = False


@dataclass
class _Kill:
    fault: Fault
    step: int
    done: bool = False


class FaultDriver:
    """Supervisor hook (``on_poll``) that runs the timed faults; see the module docstring."""

    def __init__(self, plan: RunPlan, faults: Sequence[Fault], *, net: FleetNetwork | None, respawn: bool,
                 log: Any = None, link: LinkSetup | None = None) -> None:
        self.plan = plan
        self.link = link  # free-running: loss and rate still to apply at fleet time 0
        self.T = plan.scenario.control_period
        self.net = net
        self.respawn = respawn
        self.windows = [_Window(f) for f in faults if f.kind in ("partition", "leader_silent")]
        self.kills = sorted((_Kill(f, max(1, math.ceil(f.at / self.T - 1e-9))) for f in faults if f.kind == "kill"),
                            key=lambda k: k.step)
        self.events: list[str] = []
        self.log = log or (lambda line: None)
        self.tracker: Any = None
        self.respawns = 0
        self._t0 = time.monotonic()

    def note(self, text: str) -> None:
        line = f"fault [{time.monotonic() - self._t0:6.1f} s]: {text}"
        self.events.append(line)
        self.log(line)

    @property
    def free(self) -> bool:
        return self.plan.mode == "free"

    def run_time(self, master: Any) -> float:
        """The run's time [s]: sim time of the step about to start, or fleet time (-1 before the start)."""
        if self.free:
            return master.fleet_now() / 1e9 if master.started else -1.0
        return float(master.next_tick * self.T)

    def where(self, master: Any) -> str:
        return f"at fleet time {self.run_time(master):.2f} s" if self.free else f"at step {master.next_tick}"

    def __call__(self, sup: Any, lockstep: Any, executor: Any) -> str | None:
        if self.tracker is None and self.kills and self.respawn:
            self.tracker = ResumeTracker.create(self.plan, [k.fault.node for k in self.kills])
            executor.add_node(self.tracker)
        pending = [k for k in self.kills if not k.done]
        if not self.free:
            lockstep.hold_at = pending[0].step if pending else None
        now_t = self.run_time(lockstep)
        # free-running: once /fleet/start is out (every node discovered, first samples exchanged), before
        # fleet time 0, so that changing the qdiscs costs no sample of the run
        if self.link is not None and self.link.actions and (not self.free or lockstep.started):
            try:
                self.link.apply()
            except NetworkError as exc:
                return f"fault: setting the link faults failed: {exc}"
            self.note(f"loss and rate limits on the links from now on ({self.where(lockstep)})")
        wall = time.monotonic()
        for w in self.windows:
            if w.done:
                continue
            if w.ends_wall is None and now_t >= w.fault.start:
                w.ends_wall = wall + (w.fault.end - w.fault.start)
                self._window(sup, lockstep, w.fault, begin=True)
            elif w.ends_wall is not None and wall >= w.ends_wall:
                w.done = True
                self._window(sup, lockstep, w.fault, begin=False)
        if pending and self.free:
            k = pending[0]
            if now_t >= k.fault.at:  # free-running: no barrier to cut at; the sea does not wait
                return self._kill(sup, k, lockstep)
        elif pending:
            k = pending[0]
            # the cut: every node is done with step k - 1 and the recorder holds it all (what the
            # victim published but the recorder has not received yet would die with it)
            if (lockstep.next_tick == k.step and lockstep.step_complete(k.step - 1)
                    and (self.plan.bag_dir is None or lockstep.recorded >= k.step - 1)):
                return self._kill(sup, k, lockstep)
        return None

    def _window(self, sup: Any, lockstep: Any, f: Fault, *, begin: bool) -> None:
        if f.kind == "partition":
            assert self.net is not None
            self.net.set_link(f.host, up=not begin)
            self.note(f"host {f.host} link {'down' if begin else 'up'} (partition) {self.where(lockstep)}")
        else:
            child = child_of(sup.children, f"/leader/{LEADER_NODE}")
            if child is not None and child.proc is not None and child.proc.poll() is None:
                os.killpg(child.proc.pid, signal.SIGSTOP if begin else signal.SIGCONT)
            self.note(f"leader {'silent (SIGSTOP)' if begin else 'resumed (SIGCONT)'} {self.where(lockstep)}")

    def _kill(self, sup: Any, k: _Kill, master: Any) -> str | None:
        resume: dict[str, Any] | None = None
        if self.respawn:
            resume = self.tracker.resume_parameters(k.fault.node, None if self.free else k.step)
            if resume is None:
                return None  # its last values are not in yet: (stay held and) ask again next turn
        child = child_of(sup.children, k.fault.node)
        k.done = True
        if child is None or child.proc is None or child.proc.poll() is not None:
            return f"fault: cannot kill {k.fault.node}: its process is not running"
        os.killpg(child.proc.pid, signal.SIGKILL)
        child.proc.wait(timeout=30)
        self.note(f"killed {k.fault.node} (process {child.name}, pid {child.proc.pid}) "
                  + (self.where(master) if self.free else f"before step {k.step}"))
        if resume is not None:
            self.respawns += 1
            path = self.plan.run_dir / "params" / "resume" / f"{child.name}.{self.respawns}.yaml"
            path.parent.mkdir(exist_ok=True)
            _write_params(path, k.fault.node, resume)
            sup.start_child(child, ["--params-file", str(path)])
            self.note(f"respawned {k.fault.node} (pid {child.proc.pid}) resumed with "
                      + ", ".join(f"{n} = {v}" for n, v in resume.items()))
        return None


class ResumeTracker:
    """A node in the supervisor that keeps the last published values a respawn resumes from."""

    @staticmethod
    def create(plan: RunPlan, fqns: Sequence[str]) -> Any:
        from geometry_msgs.msg import TwistStamped, Vector3Stamped
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        from fleet_ros.qos import INPUT_QOS

        class _Tracker(Node):
            def __init__(self) -> None:
                super().__init__("fault_resume", namespace="/")
                self.values: dict[str, dict[int, tuple[float, float, float]]] = {}
                names = [f.name for f in plan.scenario.followers]
                self.quantizers = {}
                self.subs: list[Any] = []
                for fqn in fqns:
                    ns, _, node = fqn.strip("/").rpartition("/")
                    if node == CONTROLLER_NODE:
                        # the layout table's JointState: position = (thetahat, thetahat_dot, kappa)
                        self._watch(JointState, f"/{ns}/thetahat",
                                    lambda m: (m.position[0], m.position[1], m.position[2]))
                    elif node == QUANTIZER_NODE:
                        self._watch(Vector3Stamped, f"/{ns}/q_eta", lambda m: (m.vector.x, m.vector.y, m.vector.z))
                        self._watch(TwistStamped, f"/{ns}/q_vbar",
                                    lambda m: (m.twist.linear.x, m.twist.linear.y, m.twist.angular.z))
                        self.quantizers[fqn] = quantizer_from_parameters(
                            quantizer_parameters(plan.scenario, names.index(ns)))

            def _watch(self, msg_type: Any, topic: str, get: Any) -> None:
                store = self.values.setdefault(topic, {})

                def on_msg(m: Any) -> None:
                    stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                    store[stamp] = get(m)
                    if len(store) > 8:  # the last few are all a resume needs
                        del store[min(store)]

                self.subs.append(self.create_subscription(msg_type, topic, on_msg, INPUT_QOS))

            def _at(self, topic: str, step: int | None) -> tuple[float, float, float] | None:
                store = self.values[topic]
                if step is None:  # free-running: the newest
                    return store[max(store)] if store else None
                return store.get(step * plan.scenario.period_ns)

            def resume_parameters(self, fqn: str, step: int | None) -> dict[str, Any] | None:
                """Parameters that resume ``fqn`` at lockstep step ``step`` (None: free-running, from the newest)."""
                ns, _, node = fqn.strip("/").rpartition("/")
                T = plan.scenario.control_period
                if node == CONTROLLER_NODE:
                    th = self._at(f"/{ns}/thetahat", None if step is None else step - 1)
                    if th is None:
                        return None
                    # thetahat_(k-1) + T thetahat_dot_(k-1): the value the controller would use next
                    out: dict[str, Any] = {"initial.thetahat": th[0] + T * th[1]}
                    if step is not None:
                        out["initial.step"] = step
                    return out
                q_eta = self._at(f"/{ns}/q_eta", step)
                q_vbar = self._at(f"/{ns}/q_vbar", step)
                if q_eta is None or q_vbar is None:
                    return None
                memory = self.quantizers[fqn].memory_for(q_eta, q_vbar)
                out = {"initial_memory": memory}
                if step is not None:
                    out["initial_sample"] = step + 1
                return out

        return _Tracker()


def faults_metadata(faults: Sequence[Fault], hosts: Mapping[str, str] | None, link: LinkSetup | None,
                    respawn: bool) -> dict[str, str]:
    """The bag metadata entries that say where everything ran and what went wrong on purpose."""
    out: dict[str, str] = {}
    if hosts is not None:
        by_host: dict[str, list[str]] = {}
        for fqn, h in hosts.items():
            by_host.setdefault(h, []).append(fqn)
        out["hosts"] = "; ".join(f"{h}: {', '.join(n)}" for h, n in by_host.items())
    if faults:
        out["faults"] = "; ".join(f.describe() for f in faults) + ("; --respawn" if respawn else "")
    if link is not None and link.lines:
        out["links"] = "; ".join(link.lines)
    return out


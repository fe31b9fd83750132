"""vessel_controller: the cooperative adaptive tracking law (20)-(26) of one follower.

Subscribes to its own ``q_eta``, ``q_vbar``; to ``q_eta``, ``q_vbar``,
``alpha``, ``alpha_dot`` of each in-neighbour (a_ik > 0); to ``/leader/p0``,
``/leader/p0_dot`` when b_i > 0; nothing else that carries state. On a graph
with cycles the neighbours' alpha comes from ``alpha_sweep`` /
``alpha_dot_sweep``: ``alpha_sweeps`` Jacobi sweeps of the neighbour
iteration per step, each using only the in-neighbours' previous iterate.

Per step k, once its inputs stamped t_k are in, it publishes ``alpha``,
``alpha_dot`` (the neighbours wait for them), ``e1``, ``e2``, ``thetahat``
and last ``tau`` (so the plant's next state implies this controller is done
with the step), and steps thetahat_(k+1) = thetahat_k + T thetahat_dot_k.

Communication policy (``communication.*``, fleet_core.communication): in
lockstep every value still goes out every step (the step handshake), and
this controller holds of each input what its sender's rule lets through
(one gate per input, as the in-process simulator does), so lockstep stays
bit for bit the in-process run; its own q(eta), q(vbar) likewise under
``own_q: held``, as received under ``own_q: current`` (on board). In
free-running mode it publishes ``alpha``, ``alpha_dot`` only when their
rules let them out (the tick of fleet time t is t // T), and holds the
newest message of every input.

Free-running mode (``timing.mode: free``): it keeps the newest message of
every input (zero-order hold; zero before the first) and ticks once per
period j of its clock (due at its plant's sample j): as soon as its own
sample of the period is in (its q(vbar), the last message of a sample, or,
on board, its quantizer's word) and the every-tick inputs it waits for
(the leader's p0, p0_dot and, on an acyclic graph, the in-neighbours' alpha,
alpha_dot, when their rules send every tick) are stamped in the period, and
at the latest at ``timing.deadline`` after the due time, on what it holds.
Each tick computes the same three kernels from what it holds; the
neighbours' alpha is the one of their latest tick (on a graph with cycles
the neighbour iteration of (24) thus runs across ticks, from zero). thetahat is stepped by explicit Euler over the time that really
elapsed between two ticks. Per tick it publishes ``input_stamps`` (the stamp
of every input it used) besides its outputs. An input older than
``max_input_age`` at use is *stale*: reported (log, ``/diagnostics``, the
tick's ``input_stamps``) and still held, the leader's p0 and p0_dot
included (README, "Free-running mode": what the fleet then does).

No windup while blind: a tick at which an input is stale, or at which its
``tau`` writer has matched no subscription of its own namespace (the plant
does not hear it), still computes and publishes tau, but its thetahat_dot is
not integrated into the next thetahat (the adaptation would integrate an
error the plant never saw, or one it sees only through values it no longer
gets). When its *own* q is stale (it no longer sees its vessel) it
publishes tau = 0 (steering a state it cannot see drives the hull away: the
plant coasts instead, as after tau_timeout). The tick's ``input_stamps``
says which (key ``adapt``: "1", "0", or "off" for tau = 0), and the offline
check recomputes the chain and tau with it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node

from fleet_core.communication import EventGate
from fleet_core.controller import GAIN_PARAMS, VARIANT_PARAM, ZERO3
from fleet_core.params import (CONTROLLER_INITIAL_PARAMS, GRAPH_PARAMS, MODEL_PARAMS, ControllerConfig,
                               communication_from_parameters, controller_from_parameters)
from fleet_core.timing import MAX_INPUT_AGE_PARAM, NodeClock, ns_to_seconds, seconds_to_ns
from fleet_ros.stamps import lockstep_step
from fleet_ros.free_ticker import FreeTicker, clock_of, horizon_of, is_free, timing_params
from fleet_ros.stamped_io import GatedOut, NamedOut, StampedOut, Unpublished, subscribe_stamped
from fleet_ros.wire import StatusWire
from fleet_ros.node_main import main_for
from fleet_ros.rejoin import Rejoin
from fleet_ros.node_params import (COMMON_PARAMS, PUBLISH_DERIVED, ParamSpec, build_config, communication_params,
                                   declare)
from fleet_ros.qos import DIAGNOSTICS_QOS, FREE_QOS, INPUT_QOS, STEP_QOS, SWEEP_QOS, event_qos
from fleet_ros.topics import DIAGNOSTICS_TOPIC
from fleet_ros.recording import hold_records, recorded_publisher, release_records

Vec3 = tuple[float, float, float]

PARAMS = COMMON_PARAMS + (
    *ParamSpec.of(GRAPH_PARAMS),  # its row of the graph: followers, leader_weight, neighbours, ... (fleet_core.params)
    *ParamSpec.of(MODEL_PARAMS),  # M, coriolis, damping.* (fleet_core.params)
    *ParamSpec.of(GAIN_PARAMS),  # gains.* (fleet_core.controller.GAIN_FIELDS)
    *ParamSpec.of(CONTROLLER_INITIAL_PARAMS),  # initial.thetahat (fleet_core.controller.INITIAL_THETAHAT)
    ParamSpec("initial.step", 0, "first control step (a respawned controller resumes at its step with the "
                                 "thetahat it would have had); earlier inputs are ignored", 0, 2**62),
    ParamSpec("respawned", False, "free mode: started again after a kill (--respawn): acts only once the fleet "
              "clock has matched every edge of it again, and reports where it resumed from (fleet_ros.rejoin)"),
    *ParamSpec.of((VARIANT_PARAM,)),  # fleet_core.controller.VARIANTS
    ParamSpec("steps", 0, "control steps of the run (0: unbounded); no work starts on step >= steps", 0, 2**62),
    *ParamSpec.of((MAX_INPUT_AGE_PARAM,)),  # max_input_age (fleet_core.timing.MAX_INPUT_AGE)
    PUBLISH_DERIVED,
    *communication_params(),
    *timing_params(deadline=True),
)

#: input_stamps' adapt value of a tick whose own q is stale: no adaptation and tau = 0 (fleet_analysis.free_load).
OWN_STALE = "off"

#: Status levels of diagnostic_msgs/DiagnosticStatus (bytes in rclpy).
_OK, _WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN
#: A tick at which no input is stale.
_NONE_STALE: frozenset[int] = frozenset()


class _Step:
    """Inputs of one control step as they arrive."""

    __slots__ = ("own_qe", "own_qv", "nq_e", "nq_v", "p0", "p0_dot", "alpha", "alpha_dot", "errors", "own_q")

    def __init__(self, n: int) -> None:
        self.own_qe: Vec3 | None = None
        self.own_qv: Vec3 | None = None
        self.nq_e: list[Vec3 | None] = [None] * n
        self.nq_v: list[Vec3 | None] = [None] * n
        self.p0: Vec3 | None = None
        self.p0_dot: Vec3 | None = None
        # per neighbour: iterates received (final alpha on acyclic graphs)
        self.alpha: list[list[Vec3]] = [[] for _ in range(n)]
        self.alpha_dot: list[list[Vec3]] = [[] for _ in range(n)]
        self.errors: tuple[Vec3, Vec3] | None = None
        self.own_q: tuple[Vec3, Vec3] = (ZERO3, ZERO3)  # what the policy lets this controller hold of its own q


#: Where a received value goes in a step's inputs.
_Store = Callable[[_Step, Vec3], None]


def _neighbour_stores(j: int) -> tuple[_Store, _Store, _Store, _Store]:
    """Where in-neighbour j's q(eta), q(vbar), alpha and alpha_dot go in a step's inputs."""

    def q_eta(s: _Step, v: Vec3) -> None:
        s.nq_e[j] = v

    def q_vbar(s: _Step, v: Vec3) -> None:
        s.nq_v[j] = v

    def alpha(s: _Step, v: Vec3) -> None:
        s.alpha[j].append(v)

    def alpha_dot(s: _Step, v: Vec3) -> None:
        s.alpha_dot[j].append(v)

    return q_eta, q_vbar, alpha, alpha_dot


class VesselControllerNode(Node):
    """Controller of one follower; see the module docstring."""

    def __init__(self, *, node_name: str = "controller", namespace: str | None = None,
                 cli_args: list[str] | None = None) -> None:
        # cli_args: node-local ROS arguments (a spare becoming this node after a kill passes its resume
        # parameters so: fleet_ros.spare)
        super().__init__(node_name, namespace=namespace, cli_args=cli_args)
        values = declare(self, PARAMS)
        cfg: ControllerConfig = build_config(self, controller_from_parameters, values)
        self.cfg = cfg
        self.law = cfg.law
        self.period = cfg.control_period
        self.period_ns = round(self.period * 1e9)
        self.thetahat = cfg.thetahat0
        self.steps = int(values["steps"])
        self.first_step = int(values["initial.step"])
        self.k = self.first_step
        self.sweep = 1  # next sweep of the neighbour iteration at step k
        self.iterate: tuple[Vec3, Vec3] = (ZERO3, ZERO3)
        self.pending: dict[int, _Step] = {}
        n = len(cfg.neighbours)
        self._n = n
        ns = self.get_namespace().strip("/")
        self.body_frame = f"{ns}/base_link" if ns else "base_link"

        pns = self.period_ns
        self.free = bool(build_config(self, is_free, values))
        self.policy = build_config(self, communication_from_parameters, values)
        out_qos = FREE_QOS if self.free else STEP_QOS
        alpha_qos = event_qos(self.policy.reliability, FREE_QOS)[0] if self.free else STEP_QOS
        self.out_alpha = StampedOut(self, TwistStamped, "alpha", alpha_qos, pns)
        self.out_alpha_dot = StampedOut(self, AccelStamped, "alpha_dot", alpha_qos, pns)
        # a graph with a cycle has alpha_sweeps >= 2 (CommunicationGraph.jacobi_sweeps)
        self.cyclic = cfg.alpha_sweeps > 1
        if self.free:
            self._init_free(values, out_qos)
            return
        if self.cyclic:
            self.out_alpha_sweep = StampedOut(self, TwistStamped, "alpha_sweep", SWEEP_QOS, pns)
            self.out_alpha_dot_sweep = StampedOut(self, AccelStamped, "alpha_dot_sweep", SWEEP_QOS, pns)
        self.out_tau = StampedOut(self, WrenchStamped, "tau", STEP_QOS, pns, self.body_frame)
        self._derived_outputs(bool(values["publish_derived"]), STEP_QOS)
        # what this controller holds of each input: its sender's rule replayed (one gate per input)
        rule, T = self.policy.rule, self.period
        self.rx_own = (EventGate(rule("q_eta"), T), EventGate(rule("q_vbar"), T))
        self.own_current = self.policy.own_q == "current"
        self.rx_q = [(EventGate(rule("q_eta"), T), EventGate(rule("q_vbar"), T)) for _ in cfg.neighbours]
        # on a graph with cycles alpha is held as sent (the scenario allows no other rule there)
        self.rx_alpha = [(EventGate(rule("alpha"), T), EventGate(rule("alpha_dot"), T)) for _ in cfg.neighbours]
        self.rx_leader = (EventGate(rule("p0"), T), EventGate(rule("p0_dot"), T))

        self.subs: list[Any] = [
            self._sub(Vector3Stamped, "q_eta", lambda s, v: setattr(s, "own_qe", v)),
            self._sub(TwistStamped, "q_vbar", lambda s, v: setattr(s, "own_qv", v)),
        ]
        suffix = "_sweep" if self.cyclic else ""
        for j, nb in enumerate(cfg.neighbours):
            q_eta, q_vbar, alpha, alpha_dot = _neighbour_stores(j)
            self.subs += [
                self._sub(Vector3Stamped, f"/{nb}/q_eta", q_eta),
                self._sub(TwistStamped, f"/{nb}/q_vbar", q_vbar),
                self._sub(TwistStamped, f"/{nb}/alpha{suffix}", alpha),
                self._sub(AccelStamped, f"/{nb}/alpha_dot{suffix}", alpha_dot),
            ]
        if cfg.receives_leader:
            self.subs += [
                self._sub(Vector3Stamped, "/leader/p0", lambda s, v: setattr(s, "p0", v)),
                self._sub(TwistStamped, "/leader/p0_dot", lambda s, v: setattr(s, "p0_dot", v)),
            ]

    def _derived_outputs(self, publish: bool, qos: Any) -> None:
        """e1, e2 and thetahat: published, or (publish_derived false) computed and dropped."""
        self.out_e1: StampedOut | Unpublished
        self.out_e2: StampedOut | Unpublished
        self.out_thetahat: StampedOut | Unpublished
        if not publish:
            self.out_e1 = self.out_e2 = self.out_thetahat = Unpublished()
            return
        self.out_e1 = StampedOut(self, Vector3Stamped, "e1", qos, self.period_ns)
        self.out_e2 = StampedOut(self, Vector3Stamped, "e2", qos, self.period_ns)
        self.out_thetahat = NamedOut(self, "thetahat", qos, self.period_ns)  # the layout table's JointState

    # --- free-running mode -------------------------------------------------------

    def _init_free(self, values: dict[str, Any], qos: Any) -> None:
        cfg = self.cfg
        pns = self.period_ns
        self.out_tau = StampedOut(self, WrenchStamped, "tau", qos, pns, self.body_frame)
        self._derived_outputs(bool(values["publish_derived"]), qos)
        self.pub_stamps = recorded_publisher(self, DiagnosticArray, "input_stamps", qos, quiet_unmatched=True)
        self.pub_diag = recorded_publisher(self, DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        ns = self.get_namespace().rstrip("/")
        # input slots, in the order the kernels take them (README, input_stamps)
        # own_q current: its own q on board (the quantizer's *_local topics), not what crosses the links
        own = "_local" if self.policy.own_q == "current" else ""
        slots: list[tuple[Any, str]] = [(Vector3Stamped, f"{ns}/q_eta{own}"), (TwistStamped, f"{ns}/q_vbar{own}")]
        for nb in cfg.neighbours:
            slots += [(Vector3Stamped, f"/{nb}/q_eta"), (TwistStamped, f"/{nb}/q_vbar"),
                      (TwistStamped, f"/{nb}/alpha"), (AccelStamped, f"/{nb}/alpha_dot")]
        if cfg.receives_leader:
            slots += [(Vector3Stamped, "/leader/p0"), (TwistStamped, "/leader/p0_dot")]
        self.input_topics = [topic for _, topic in slots]
        self.held: list[Vec3] = [ZERO3] * len(slots)
        self.held_ns: list[int] = [-1] * len(slots)
        # what readiness needs: every q and the leader (the neighbours' alpha comes with their first tick)
        self.needed = [i for i, t in enumerate(self.input_topics) if not t.endswith(("/alpha", "/alpha_dot"))]
        self.max_age_ns = seconds_to_ns(float(values["max_input_age"]))
        self.add_on_set_parameters_callback(self._on_set_free)
        self.stale: frozenset[int] = _NONE_STALE
        self.prev_tick_ns: int | None = None
        self.prev_thetahat_dot = 0.0
        input_qos = event_qos(self.policy.reliability, FREE_QOS)[1]
        # the on-board q (own_q current) is reliable and latched whatever the policy: it crosses no link, and a
        # best-effort reader would never get the value latched before it matched
        self.subs = [subscribe_stamped(self, mt, topic, INPUT_QOS if topic.endswith("_local") else input_qos,
                                       self._holder(i), self._ignored, delayed=True)
                     for i, (mt, topic) in enumerate(slots)]
        # what goes out of alpha, alpha_dot (the tick of fleet time t is t // T)
        self.tx_alpha = GatedOut(self.out_alpha, self.policy.alpha, self.period)
        self.tx_alpha_dot = GatedOut(self.out_alpha_dot, self.policy.alpha_dot, self.period)
        # the per-tick input stamps as serialized CDR (no message object: fleet_ros.wire.StatusWire); the last
        # key says whether the tick adapts (fleet_analysis.free_load.ADAPT_KEY)
        self.stamps_wire = StatusWire(self.get_fully_qualified_name(), ns.strip("/"), [*self.input_topics, "adapt"])
        self.adapt = "1"
        self.adapting = True
        # what tau_heard asks the connection report every tick (rclpy calls, looked up once)
        self.tau_topic = self.out_tau.publisher.topic_name
        self.own_prefix = ns + "/"
        self._init_sample_driven(values)
        self.rejoin = Rejoin(self, self.ticker.fleet) if values["respawned"] else None
        self.diag_timer = self.create_timer(1.0, self.publish_diagnostics)
        self.was_ready = False

    def _init_sample_driven(self, values: dict[str, Any]) -> None:
        """Tick j as soon as its own sample j and the every-tick inputs it waits for are in; else at the deadline."""
        self.clock = clock_of(values)
        self.last_period = -1  # the period of the last tick
        self.sample_ns = -1  # stamp of the newest own sample known to be in
        self.own_direct = False  # on board (fleet_runtime.chain): the quantizer says when a sample is in
        topics = self.input_topics
        every = [k for k in ("p0", "p0_dot", "alpha", "alpha_dot") if self.policy.rule(k).send == "every_tick"]
        waited = [f"/leader/{k}" for k in every if k.startswith("p0")]
        if not self.cyclic:  # on a graph with cycles the neighbours' alpha of this period waits for this one's
            waited += [f"/{nb}/{k}" for nb in self.cfg.neighbours for k in every if k.startswith("alpha")]
        self.waits = [i for i, t in enumerate(topics) if t in waited]
        self._waited = set(self.waits)
        self.deadline_ns = deadline = seconds_to_ns(float(values["timing.deadline"]))
        at_deadline = NodeClock(self.clock.period_ns, self.clock.phase_ns + deadline)
        self.ticker = FreeTicker(self, at_deadline, self.on_deadline, horizon_ns=horizon_of(values))
        #: on board: the one-shot deadline its sample arms (deadline_on_board), and whether it is armed
        self.deadline_timer: Any = None
        self._armed = False

    def deadline_on_board(self) -> None:
        """On board (fleet_runtime.chain): its quantizer hands it every sample by a direct call in the plant's
        tick, so the sample arms the deadline (a one-shot timer at the period's deadline, armed only while the tick
        still waits for an input, put back when the tick came) instead of the ticker's periodic timer, which woke
        the process every period, mostly to find the period ticked already (a wake-up costs a vessel process
        about as much CPU as a tick's arithmetic)."""
        self.own_direct = True
        self.ticker.hand_over()
        self.deadline_timer = self.create_timer(self.clock.period_ns / 1e9, self._deadline_due, autostart=False)

    def own_sample(self, stamp_ns: int) -> None:
        """Its own sample stamped ``stamp_ns`` is in (its q as it stands after it): tick if the period is due
        (on board: else arm the period's deadline)."""
        if stamp_ns > self.sample_ns:
            self.sample_ns = stamp_ns
        self.try_tick()
        if self.deadline_timer is not None:
            self._arm_deadline()

    def _arm_deadline(self) -> None:
        """The one-shot deadline of the current period, unless it ticked already (at once if it is past)."""
        open_period = self._open_period()
        if open_period is None:
            return
        t, j = open_period
        wait = self.clock.due(j) + self.deadline_ns - t
        if wait <= 0:  # the sample came after the deadline (a late plant tick): no reason to wait longer
            self._deadline_due()
            return
        timer = self.deadline_timer
        timer.timer_period_ns = wait
        timer.reset()
        self._armed = True

    def _disarm(self) -> None:
        # reset, then cancel: rclpy's EventsExecutor plans its next wake-up again when a timer is reset (not when
        # it is cancelled), and then finds this one cancelled, so the deadline wakes nobody
        self._armed = False
        self.deadline_timer.reset()
        self.deadline_timer.cancel()

    def _deadline_due(self) -> None:
        """The armed deadline (on board): tick on what it holds, unless the period ticked already."""
        if self._armed:
            self._disarm()
        t = self.ticker.fleet.now()
        if t <= self.ticker.end_ns:
            part = hold_records()  # the tick's records in one write call (fleet_ros.recording)
            try:
                self.on_deadline(t)
            finally:
                release_records(part)

    def _open_period(self) -> tuple[int, int] | None:
        """(fleet time now, its period j) when the fleet runs and period j has not ticked yet, else None."""
        fleet = self.ticker.fleet
        if not fleet.started:
            return None
        t = fleet.now()
        j = self.clock.tick_of(t)
        if j <= self.last_period or j < 0:
            return None
        return t, j

    def try_tick(self) -> None:
        """Tick now if this period has not ticked yet and everything it waits for is stamped in it."""
        open_period = self._open_period()
        if open_period is None:
            return
        t, j = open_period
        due = self.clock.due(j)
        if self.sample_ns < due:
            return
        held_ns = self.held_ns
        for i in self.waits:
            if held_ns[i] < due:
                return
        if t <= self.ticker.end_ns:
            self.last_period = j
            if self._armed:
                self._disarm()
            self.on_tick(t)

    def on_deadline(self, t: int) -> None:
        """The deadline of period j: tick on what it holds, unless the period has ticked already."""
        j = self.clock.tick_of(t)
        if j > self.last_period:
            self.last_period = j
            self.on_tick(t)

    def _on_set_free(self, params: list[Any]) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        for p in params:
            if p.name == "max_input_age":
                self.max_age_ns = seconds_to_ns(float(p.value))
        return SetParametersResult(successful=True)

    def _ignored(self, reason: str) -> None:
        self.get_logger().error(f"ignored {reason}")

    def _holder(self, i: int) -> Callable[[int, tuple[float, ...]], None]:
        held, held_ns = self.held, self.held_ns

        def callback(stamp_ns: int, value: tuple[float, ...]) -> None:
            if stamp_ns >= held_ns[i]:  # the newest wins
                held[i], held_ns[i] = value, stamp_ns  # type: ignore[assignment]
            if not self.was_ready and self.ready:
                self.was_ready = True
                self.publish_diagnostics()
            if i == 1 and not self.own_direct:  # q(vbar): the quantizer's last message of a sample
                self.own_sample(stamp_ns)
            elif i in self._waited:
                self.try_tick()

        return callback

    @property
    def ready(self) -> bool:
        """Holds every quantized state and leader value it needs (the run may start)."""
        return all(self.held_ns[i] >= 0 for i in self.needed)

    def on_tick(self, t: int) -> None:
        """One control instant at fleet time t from the inputs held: never waits."""
        if not self.was_ready:
            # only a respawned controller gets here (the fleet clock starts a run once every controller
            # is ready): no control from inputs it has never received; the plant holds the last tau
            return
        if self.rejoin is not None:
            if not self.rejoin.cleared:
                return  # respawned, not every edge matched again: its outputs would reach nobody
            self.rejoin.resumed(t, {"thetahat": repr(self.thetahat)})  # the first tick: thetahat as resumed
            self.rejoin = None
        if self.prev_tick_ns is not None:
            # explicit Euler over the time that really elapsed since the previous tick
            self.thetahat = self.thetahat + ns_to_seconds(t - self.prev_tick_ns) * self.prev_thetahat_dot
        h = self.held
        n = self._n
        qe, qv = h[0], h[1]
        nq = [(h[2 + 4 * j], h[3 + 4 * j]) for j in range(n)]
        nal = [(h[4 + 4 * j], h[5 + 4 * j]) for j in range(n)]
        p0, p0_dot = (h[-2], h[-1]) if self.cfg.receives_leader else (ZERO3, ZERO3)
        law = self.law
        e1, e1_dot = law.tracking_errors(qe, qv, nq, p0, p0_dot)
        alpha, alpha_dot = law.virtual_control(e1, e1_dot, nal)
        out = law.control(qe, qv, e1, alpha, alpha_dot, self.thetahat)
        self.tx_alpha.offer(t, alpha)
        self.tx_alpha_dot.offer(t, alpha_dot)
        self.out_e1.publish_at(t, e1)
        self.out_e2.publish_at(t, out.e2)
        self.out_thetahat.publish_at(t, (self.thetahat, out.thetahat_dot, out.kappa))
        adapting = self.publish_input_stamps(t)
        self.out_tau.publish_at(t, ZERO3 if self.adapt == OWN_STALE else out.tau)
        self.prev_tick_ns = t
        self.prev_thetahat_dot = out.thetahat_dot if adapting else 0.0  # blind: no windup
        self.k += 1

    def tau_heard(self) -> bool:
        """Has the tau writer matched a subscription of this follower's namespace (its plant)?"""
        peers = self.ticker.fleet.connections.peers_of("pub", self.tau_topic)
        prefix = self.own_prefix
        return any(peer.startswith(prefix) for peer in peers)

    def publish_input_stamps(self, t: int) -> bool:
        """The stamps of the inputs this tick used; flags the stale ones. Returns whether this tick adapts
        (no input stale and tau heard), which it records too."""
        limit = t - self.max_age_ns
        held_ns = self.held_ns
        stale = frozenset(i for i, s in enumerate(held_ns) if s < limit) if min(held_ns) < limit else _NONE_STALE
        heard = self.tau_heard()
        adapting = not stale and heard
        # its own q (slots 0, 1) stale: it does not see its vessel any more; tau 0
        self.adapt = "1" if adapting else OWN_STALE if stale & {0, 1} else "0"
        if adapting != self.adapting:
            self.adapting = adapting
            self.get_logger().warning(
                f"thetahat frozen at fleet time {t / 1e9:.3f} s: "
                + ("inputs stale" if stale else "its tau is not heard (no plant matched)")
                if not adapting else f"thetahat adapting again at fleet time {t / 1e9:.3f} s")
        if stale:
            level, message = _WARN, "stale: " + ", ".join(self.input_topics[i] for i in sorted(stale))
        else:
            level, message = _OK, ""
        values = [b"%d" % s for s in held_ns]
        values.append(self.adapt.encode())
        self.pub_stamps.publish(self.stamps_wire.encode(t, level, message, values))
        if stale != self.stale:
            for i in sorted(stale - self.stale):
                age = "never received" if self.held_ns[i] < 0 else f"{(t - self.held_ns[i]) / 1e9:.3f} s old"
                self.get_logger().warning(f"stale input {self.input_topics[i]}: {age} at fleet time {t / 1e9:.3f} s "
                                          f"(max_input_age {self.max_age_ns / 1e9:g} s); holding its last value")
            for i in sorted(self.stale - stale):
                self.get_logger().info(f"input {self.input_topics[i]} fresh again at fleet time {t / 1e9:.3f} s")
            self.stale = stale
            self.publish_diagnostics(t)
        return adapting

    def publish_diagnostics(self, t: int | None = None) -> None:
        """/diagnostics: readiness, stale inputs and the age of every input (1 Hz and on change)."""
        if t is None:
            t = self.ticker.fleet.now() if self.ticker.fleet.started else 0
        status = DiagnosticStatus(name=self.get_fully_qualified_name(),
                                  hardware_id=self.get_namespace().strip("/"))
        missing = [self.input_topics[i] for i in self.needed if self.held_ns[i] < 0]
        if missing:
            status.level, status.message = _WARN, "waiting for: " + ", ".join(missing)
        elif self.stale:
            status.level = _WARN
            status.message = "stale: " + ", ".join(self.input_topics[i] for i in sorted(self.stale))
        else:
            status.level, status.message = _OK, "ready" if not self.ticker.fleet.started else "running"
        status.values = [KeyValue(key="ready", value=str(not missing).lower())] + [
            KeyValue(key=f"age {topic}", value="none" if s < 0 else f"{(t - s) / 1e9:.6f}")
            for topic, s in zip(self.input_topics, self.held_ns)]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(max(t, 0), 1_000_000_000)
        self.pub_diag.publish(msg)

    # --- lockstep mode -------------------------------------------------------------

    def _sub(self, msg_type: Any, topic: str, store: Callable[[_Step, Vec3], None]) -> Any:
        what = f"message on {topic}"

        def callback(stamp_ns: int, value: Any) -> None:
            k = lockstep_step(stamp_ns, self.period_ns, what, self.get_logger().error, current=self.k,
                              first=self.first_step)
            if k is None:
                return
            if self.steps and k >= self.steps:
                return  # a sample beyond the horizon (the plant's last state): no step follows
            step = self.pending.get(k)
            if step is None:
                step = self.pending[k] = _Step(self._n)
            store(step, value)
            if k == self.k:
                self.advance()

        return subscribe_stamped(self, msg_type, topic, INPUT_QOS, callback, self._ignored, delayed=True)

    def advance(self) -> None:
        """Run as much of step k as the inputs received allow."""
        while True:
            step = self.pending.get(self.k)
            if step is None or (self.steps and self.k >= self.steps):
                return
            law = self.law
            if step.errors is None:
                if step.own_qe is None or step.own_qv is None:
                    return
                if any(q is None for q in step.nq_e) or any(q is None for q in step.nq_v):
                    return
                if self.cfg.receives_leader and (step.p0 is None or step.p0_dot is None):
                    return
                k = self.k
                if self.own_current:  # read on board: the quantizer's output as it is
                    step.own_q = (step.own_qe, step.own_qv)
                else:
                    own_e, own_v = self.rx_own
                    step.own_q = (own_e.offer(k, step.own_qe), own_v.offer(k, step.own_qv))
                nq = [(ge.offer(k, e), gv.offer(k, v))  # type: ignore[arg-type]
                      for (ge, gv), e, v in zip(self.rx_q, step.nq_e, step.nq_v)]
                p0 = p0_dot = ZERO3
                if self.cfg.receives_leader:
                    p0 = self.rx_leader[0].offer(k, step.p0)  # type: ignore[arg-type]
                    p0_dot = self.rx_leader[1].offer(k, step.p0_dot)  # type: ignore[arg-type]
                step.errors = law.tracking_errors(step.own_q[0], step.own_q[1], nq, p0, p0_dot)
            e1, e1_dot = step.errors
            sweeps = self.cfg.alpha_sweeps
            while self.sweep <= sweeps:
                s = self.sweep
                if self.cyclic:
                    # sweep s uses the neighbours' iterate s - 1 (zero for s = 1)
                    if s > 1 and any(len(a) < s - 1 or len(d) < s - 1 for a, d in zip(step.alpha, step.alpha_dot)):
                        return
                    nbr = [(ZERO3, ZERO3) if s == 1 else (a[s - 2], d[s - 2])
                           for a, d in zip(step.alpha, step.alpha_dot)]
                else:
                    if any(not a or not d for a, d in zip(step.alpha, step.alpha_dot)):
                        return
                    nbr = [(ga.offer(self.k, a[0]), gd.offer(self.k, d[0]))
                           for (ga, gd), a, d in zip(self.rx_alpha, step.alpha, step.alpha_dot)]
                self.iterate = law.virtual_control(e1, e1_dot, nbr)
                if self.cyclic and s < sweeps:
                    self.out_alpha_sweep.publish(self.k, self.iterate[0])
                    self.out_alpha_dot_sweep.publish(self.k, self.iterate[1])
                self.sweep += 1
            self.finish_step(step)

    def finish_step(self, step: _Step) -> None:
        k = self.k
        alpha, alpha_dot = self.iterate
        e1 = step.errors[0]  # type: ignore[index]
        self.out_alpha.publish(k, alpha)
        self.out_alpha_dot.publish(k, alpha_dot)
        out = self.law.control(step.own_q[0], step.own_q[1], e1, alpha, alpha_dot, self.thetahat)
        self.out_e1.publish(k, e1)
        self.out_e2.publish(k, out.e2)
        self.out_thetahat.publish(k, (self.thetahat, out.thetahat_dot, out.kappa))
        # tau last: once the plant has it, every output of this step is out,
        # so the plant's next state tells the lockstep that this controller is done
        self.out_tau.publish(k, out.tau)
        self.thetahat = self.thetahat + self.period * out.thetahat_dot
        del self.pending[k]
        self.k = k + 1
        self.sweep = 1
        self.iterate = (ZERO3, ZERO3)


main = main_for(VesselControllerNode)


if __name__ == "__main__":
    main()

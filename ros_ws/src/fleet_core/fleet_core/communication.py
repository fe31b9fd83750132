"""Communication policies: which of a follower's messages go out, and what their receivers hold.

A follower sends four kinds of value to the controllers that read them
(:data:`TOPIC_KINDS`): q(eta) and q(vbar), its quantizer's outputs (read by
its own controller and its out-neighbours'), and alpha, alpha_dot, its
virtual control (24), (26) (read by its out-neighbours' controllers). The
paper sends every one of them at every tick; a policy sends each kind by an
:class:`EventRule`, and a receiver holds the last value it was sent
(zero-order hold). At tick k, with x the value the sender has and s the last
one it sent (at tick k_s):

* nothing goes out while ``k - k_s`` is below the rule's minimum inter-event
  time (in ticks, :meth:`EventRule.ticks`): no policy floods a link (no Zeno
  behaviour);
* otherwise x goes out if it is an *event*: ``every_tick``: always (with a
  minimum inter-event time of m ticks, every m-th tick: a lower rate);
  ``on_change``: x differs from s in a component; ``on_delta``: a component
  moved by more than ``max(threshold_c, relative * |s_c|)`` (send-on-delta);
* or, failing that, if the rule's heartbeat is due (``k - k_s`` at least the
  heartbeat, in ticks): x goes out all the same, so a receiver's value is
  never older than the heartbeat and a silent sender is noticed;
* the first tick always sends.

The ``communication:`` section of a scenario sets the rules (on top of a
named preset, :data:`PRESETS`): ``paper`` is the paper's scheme as the
project runs it (q(eta), q(vbar) on change with a 1 s heartbeat; alpha,
alpha_dot every tick: what the receivers hold is exactly what the paper's
controllers use), ``lean`` the policy for narrow links
(docs/communication.md says what it trades and how it was chosen).

:class:`EventGate` is the rule at work for one sender and one kind: the
in-process simulator keeps one per follower and kind.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from ._validate import Vec3
from .kinds import Field, Kinds

#: The kinds of value a follower sends, in the order of a scenario's ``communication:`` section.
TOPIC_KINDS = ("q_eta", "q_vbar", "alpha", "alpha_dot")
#: The kinds of value the leader sends (to the followers with b_i > 0).
LEADER_KINDS = ("p0", "p0_dot")
#: Every kind a policy has a rule for; each is the leaf of its topic (``/vessel_1/q_eta``, ``/leader/p0``).
KINDS = TOPIC_KINDS + LEADER_KINDS
#: How the messages of a policy travel (DDS reliability of the event-triggered topics, free-running).
RELIABILITIES = ("reliable", "best_effort")
#: What a follower's own controller holds of its own q: what its rules send (``held``, as its out-neighbours),
#: or the quantizer's current output (``current``: read on board, no link crossed; the rules then govern
#: only what the out-neighbours hold).
OWN_Q_MODES = ("held", "current")


@dataclass(frozen=True)
class SendMode:
    """How a rule decides an event (the module docstring): one entry of :data:`SEND_MODES`.

    An event is ``always`` one (every tick), or a component of x differing from
    the last value sent s by more than ``max(threshold_c, relative |s_c|)``:
    with ``thresholds`` the rule's own (send-on-delta), without them 0 (any
    change).
    """

    name: str
    #: what counts as an event, for the docs
    description: str
    #: every tick is an event
    always: bool = False
    #: the rule's threshold and relative fields apply (without: both are 0, any change is an event)
    thresholds: bool = False

    @property
    def holds_current(self) -> bool:
        """Whether a receiver holds the sender's current value when nothing else (a minimum gap) holds it back."""
        return not self.thresholds


#: The send modes (fleet_core.kinds).
SEND_MODES: Kinds[SendMode] = Kinds("send mode", [
    SendMode("every_tick", "every tick", always=True),
    SendMode("on_change", "any component changed"),
    SendMode("on_delta", "a component moved by more than `max(threshold_c, relative * abs(s_c))` from the last "
             "value sent s (send-on-delta)", thresholds=True),
])
#: Longest heartbeat or minimum inter-event time accepted [s].
MAX_INTERVAL = 3600.0
#: The numeric fields of a rule (``threshold`` is one such number per component), declared once: the scenario
#: section checks them, the nodes' parameters (fleet_core.params.COMMUNICATION_PARAMS) carry their ranges.
RULE_FIELDS: dict[str, Field] = {f.name: f for f in (
    Field("threshold", "absolute threshold per component", 0.0, low=0.0, unit="of the value"),
    Field("relative", "threshold relative to the last value sent", 0.0, low=0.0, high=10.0),
    Field("heartbeat", "seconds without a message after which the value goes out anyway (0: none)", 0.0, low=0.0,
          high=MAX_INTERVAL, unit="s"),
    Field("min_interval", "least seconds between two messages (0: none)", 0.0, low=0.0, high=MAX_INTERVAL,
          unit="s"),
)}
_RULE_KEYS = ("send", *RULE_FIELDS)


@dataclass(frozen=True)
class EventRule:
    """When one kind of value goes out (module docstring). Times in seconds, thresholds in the value's units."""

    send: str = "every_tick"
    #: on_delta: the absolute threshold per component (x, y, psi or their rates)
    threshold: Vec3 = (0.0, 0.0, 0.0)
    #: on_delta: the threshold relative to the last value sent, per component ``relative * |s_c|``
    relative: float = 0.0
    #: seconds without a message after which the current value goes out anyway (0: none)
    heartbeat: float = 0.0
    #: least seconds between two messages (0: none)
    min_interval: float = 0.0

    @property
    def mode(self) -> SendMode:
        """Its send mode's entry in :data:`SEND_MODES` (a rule is built only with a known one)."""
        return SEND_MODES[self.send]

    def ticks(self, period: float) -> tuple[int, int]:
        """(heartbeat, minimum inter-event time) in whole ticks of ``period``, rounded up (0: none)."""
        return _ticks(self.heartbeat, period), _ticks(self.min_interval, period)

    def holds_current(self, period: float) -> bool:
        """Whether a receiver always holds the sender's current value (every tick, or on change, no minimum gap)."""
        return self.mode.holds_current and _ticks(self.min_interval, period) <= 1

    def to_document(self) -> dict[str, Any]:
        out: dict[str, Any] = {"send": self.send}
        if self.mode.thresholds:
            out.update(threshold=list(self.threshold), relative=self.relative)
        out.update(heartbeat=self.heartbeat, min_interval=self.min_interval)
        return out


def _ticks(seconds: float, period: float) -> int:
    # a time written as a multiple of T (0.05 s at T = 0.01 s) is that many ticks, not one more
    return 0 if seconds <= 0 else max(1, math.ceil(seconds / period - 1e-9))


#: Free-running under ``own_q: current``: how the quantizer hands its controller q on board
#: (``q_eta_local``, ``q_vbar_local``: every change and a 1 s heartbeat, as the paper's q; no link crossed).
ON_BOARD_RULE = EventRule("on_change", heartbeat=1.0)


@dataclass(frozen=True)
class CommunicationPolicy:
    """One :class:`EventRule` per kind of message (:data:`KINDS`), how they travel, what a controller holds of its
    own q, and the preset it started from."""

    q_eta: EventRule = field(default_factory=lambda: EventRule("on_change", heartbeat=1.0))
    q_vbar: EventRule = field(default_factory=lambda: EventRule("on_change", heartbeat=1.0))
    alpha: EventRule = field(default_factory=EventRule)
    alpha_dot: EventRule = field(default_factory=EventRule)
    p0: EventRule = field(default_factory=EventRule)
    p0_dot: EventRule = field(default_factory=EventRule)
    #: free-running: ``reliable`` (DDS repairs a lost message) or ``best_effort`` (a lost message is
    #: replaced by the next event or heartbeat: no acknowledgements, no repairs on a narrow link)
    reliability: str = "reliable"
    #: see OWN_Q_MODES
    own_q: str = "held"
    preset: str = "paper"  # DEFAULT_PRESET (below; the class is its value)

    def rule(self, kind: str) -> EventRule:
        rule: EventRule = getattr(self, kind)
        return rule

    def holds_current(self, period: float) -> bool:
        """Whether every receiver holds its sender's current value: the paper's controllers, whatever is counted."""
        return all(self.rule(kind).holds_current(period) for kind in KINDS)

    @property
    def is_paper(self) -> bool:
        return self == PRESETS[DEFAULT_PRESET]

    def to_document(self) -> dict[str, Any]:
        """The ``communication:`` section that gives this policy (every rule written out)."""
        return {"preset": self.preset, "reliability": self.reliability, "own_q": self.own_q,
                **{kind: self.rule(kind).to_document() for kind in KINDS}}


#: The preset of a scenario without ``communication:`` and of a node without a parameter file: the paper's.
DEFAULT_PRESET = CommunicationPolicy.preset
#: Named policies (``communication: {preset: NAME}``, ``--communication NAME``).
PRESETS: dict[str, CommunicationPolicy] = {
    DEFAULT_PRESET: CommunicationPolicy(),
    # the policy for narrow links (docs/communication.md, "lean" and "On the wire"): a vessel's own controller
    # reads its quantizer on board (own_q current), so the q rules govern only what crosses a link and can be
    # coarse (a coarse q(vbar) in the own velocity feedback destabilises the loop); the leader's p0, p0_dot
    # (100 messages/s each under paper) would fill a narrow link by themselves; best effort: no
    # acknowledgements and no repairs (a lost message is replaced by the next event or the 1 s heartbeat)
    "lean": CommunicationPolicy(
        q_eta=EventRule("on_change", heartbeat=1.0, min_interval=0.2),
        q_vbar=EventRule("on_delta", threshold=(0.2, 0.2, 0.2), heartbeat=1.0, min_interval=0.3),
        alpha=EventRule("on_delta", threshold=(0.2, 0.2, 0.2), relative=0.1, heartbeat=1.0, min_interval=0.3),
        alpha_dot=EventRule("on_delta", threshold=(0.2, 0.2, 0.2), relative=0.1, heartbeat=1.0, min_interval=0.3),
        p0=EventRule("on_delta", threshold=(0.005, 0.005, 0.005), heartbeat=1.0, min_interval=0.1),
        p0_dot=EventRule("on_delta", threshold=(0.002, 0.002, 0.002), heartbeat=1.0, min_interval=0.1),
        reliability="best_effort",
        own_q="current",
        preset="lean",
    ),
}


class EventGate:
    """One sender's messages of one kind under an :class:`EventRule`: :meth:`offer` each tick's value.

    ``messages`` counts what went out (heartbeats included), ``heartbeats``
    those that went out only because the heartbeat was due.
    """

    __slots__ = ("every", "current", "threshold", "relative", "heartbeat", "gap", "held", "sent_at", "messages",
                 "heartbeats", "sent")

    def __init__(self, rule: EventRule, period: float) -> None:
        self.heartbeat, self.gap = rule.ticks(period)
        mode = rule.mode
        self.every = mode.always
        # on change with no minimum gap, what a receiver holds equals x but for the sign of a zero: it is
        # given x itself, so the paper's controllers see the very bits they compute from
        self.current = rule.holds_current(period)
        self.threshold = rule.threshold if mode.thresholds else (0.0, 0.0, 0.0)
        self.relative = rule.relative if mode.thresholds else 0.0
        self.held: Vec3 | None = None
        self.sent_at = 0
        self.messages = 0
        self.heartbeats = 0
        #: whether the last :meth:`offer` sent its value (the nodes publish only then, free-running)
        self.sent = False

    def offer(self, k: int, x: Vec3) -> Vec3:
        """The value receivers hold after tick ``k`` at which the sender has ``x`` (x itself if it went out)."""
        held = self.held
        self.sent = False
        if held is not None:
            since = k - self.sent_at
            if since < self.gap:
                return held
            if not (self.every or self.is_event(x, held)):
                if not (self.heartbeat and since >= self.heartbeat):
                    return x if self.current else held
                self.heartbeats += 1
        self.held = x
        self.sent_at = k
        self.messages += 1
        self.sent = True
        return x

    def is_event(self, x: Vec3, s: Vec3) -> bool:
        """Whether ``x`` differs from the last value sent ``s`` beyond the rule's thresholds."""
        a, r = self.threshold, self.relative
        return (abs(x[0] - s[0]) > max(a[0], r * abs(s[0])) or abs(x[1] - s[1]) > max(a[1], r * abs(s[1]))
                or abs(x[2] - s[2]) > max(a[2], r * abs(s[2])))


def held_sequence(rule: EventRule, period: float, values: Sequence[Sequence[float]]) -> list[Vec3]:
    """What a receiver holds at each tick 0, 1, ... of a sender that has ``values`` then, under ``rule``."""
    gate = EventGate(rule, period)
    return [gate.offer(k, (x[0], x[1], x[2])) for k, x in enumerate(values)]


def free_running_policy(policy: CommunicationPolicy, publish: str, heartbeat: float | None) -> CommunicationPolicy:
    """The policy a free-running run's nodes apply: ``free_running.publish: every_step`` sends q(eta), q(vbar)
    every tick (for comparison), and ``free_running.heartbeat_period``, when set, is the heartbeat of those of
    the two sent on events (``run.py --publish``, ``--heartbeat``); None keeps the policy's heartbeats."""
    def q_rule(rule: EventRule) -> EventRule:
        if publish == "every_step":
            return EventRule()
        if heartbeat is None or rule.mode.always:
            return rule
        return replace(rule, heartbeat=heartbeat)

    return replace(policy, q_eta=q_rule(policy.q_eta), q_vbar=q_rule(policy.q_vbar))


# --- the scenario section -------------------------------------------------------------


def parse_communication(value: Any, path: str = "communication") -> tuple[CommunicationPolicy | None,
                                                                          list[tuple[str, str]]]:
    """The ``communication:`` section, ``{preset: NAME, <kind>: {<rule fields>}}``, and its problems.

    Each kind's fields override the preset's rule field by field (an
    ``on_delta`` kind needs its thresholds only where the preset's send mode
    was another). None (no section) is the ``paper`` preset.
    """
    if value is None:
        return PRESETS[DEFAULT_PRESET], []
    if not isinstance(value, Mapping):
        return None, [(path, f"expected a mapping {{preset: NAME, <kind>: {{...}}}}, got {type(value).__name__}")]
    problems: list[tuple[str, str]] = []
    unknown = sorted(str(k) for k in value if k not in ("preset", "reliability", "own_q", *KINDS))
    problems += [(f"{path}.{k}", f"unknown key (allowed: preset, reliability, own_q, {', '.join(KINDS)})")
                 for k in unknown]
    preset = value.get("preset", DEFAULT_PRESET)
    if preset not in PRESETS:
        problems.append((f"{path}.preset", f"unknown {preset!r}, expected one of: {', '.join(PRESETS)}"))
        return None, problems
    base = PRESETS[preset]
    rules: dict[str, Any] = {}
    for kind in KINDS:
        if kind in value:
            rule = _rule(value[kind], f"{path}.{kind}", base.rule(kind), problems)
            if rule is not None:
                rules[kind] = rule
    reliability = value.get("reliability", base.reliability)
    if reliability not in RELIABILITIES:
        problems.append((f"{path}.reliability", f"unknown {reliability!r}, expected one of: {', '.join(RELIABILITIES)}"))
    own_q = value.get("own_q", base.own_q)
    if own_q not in OWN_Q_MODES:
        problems.append((f"{path}.own_q", f"unknown {own_q!r}, expected one of: {', '.join(OWN_Q_MODES)}"))
    if problems:
        return None, problems
    policy = replace(base, reliability=reliability, own_q=own_q, **rules)
    if reliability == "best_effort":
        # nothing repairs a lost message but the next one: a kind sent on events needs a heartbeat
        problems += [(f"{path}.{kind}.heartbeat", "must be > 0 with reliability: best_effort (a lost event "
                                                  "would be held for ever)")
                     for kind in KINDS if not policy.rule(kind).mode.always and policy.rule(kind).heartbeat <= 0]
    return (None, problems) if problems else (policy, [])


def _rule(value: Any, path: str, base: EventRule, problems: list[tuple[str, str]]) -> EventRule | None:
    if not isinstance(value, Mapping):
        problems.append((path, f"expected a mapping with some of: {', '.join(_RULE_KEYS)}"))
        return None
    bad = sorted(str(k) for k in value if k not in _RULE_KEYS)
    if bad:
        problems += [(f"{path}.{k}", f"unknown key (allowed: {', '.join(_RULE_KEYS)})") for k in bad]
        return None
    before = len(problems)
    send = value.get("send", base.send)
    if send not in SEND_MODES:
        problems.append((f"{path}.send", SEND_MODES.unknown(send)))
        return None
    mode = SEND_MODES[send]
    fields: dict[str, Any] = {"send": send}
    if "threshold" in value:
        raw = value["threshold"]
        vec = raw if isinstance(raw, list) else [raw] * 3
        if len(vec) != 3 or not all(_number(x) and RULE_FIELDS["threshold"].problem(float(x)) is None for x in vec):
            problems.append((f"{path}.threshold", f"expected a number >= 0 or 3 of them (x, y, psi), got {raw!r}"))
        else:
            fields["threshold"] = tuple(float(x) for x in vec)
    for key in ("relative", "heartbeat", "min_interval"):
        if key in value:
            raw = value[key]
            why = RULE_FIELDS[key].problem(float(raw)) if _number(raw) else f"expected a number, got {raw!r}"
            if why is not None:
                problems.append((f"{path}.{key}", why))
            else:
                fields[key] = float(raw)
    rule = replace(base, **fields)
    with_thresholds = [m for m in SEND_MODES if SEND_MODES[m].thresholds]
    if not mode.thresholds and any(k in value for k in ("threshold", "relative")):
        problems.append((path, f"threshold and relative apply to send: {' or '.join(with_thresholds)} only "
                               f"(send is {send})"))
    elif mode.thresholds and rule.threshold == (0.0, 0.0, 0.0) and rule.relative == 0.0:
        problems.append((path, f"send: {send} needs a threshold or relative above 0 (on_change sends every change)"))
    return None if len(problems) > before else rule


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

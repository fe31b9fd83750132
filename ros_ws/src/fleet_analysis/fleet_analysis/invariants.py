"""Invariants of a recorded fleet run, each a pass/fail with a reason.

Pure NumPy + fleet_core, no rclpy. The inputs are the arrays of a recorded run
(:class:`fleet_analysis.check.RecordedRun`), step k at index k:

(a) ``output_set``: every recorded q(eta), q(vbar) component lies in its
    quantizer's output set (Remark 2, eq. 44);
(b) ``quantizer_replay``: the recorded q sequence equals a fresh
    :class:`~fleet_core.quantizers.StateQuantizer` (with its memory) applied to
    the recorded raw eta / vbar sequence;
(c) ``step_sequence``: no step is missing or duplicated on any per-step topic
    (stamps t_0..t_(K-1) once each; sample topics (states and q) t_0..t_K);
(d) ``control_law``: each controller's alpha, alpha_dot, e1, e2, tau,
    thetahat_dot, kappa equal eqs. (20)-(26) recomputed offline from the
    recorded inputs that controller was allowed to see (its own q, its
    in-neighbours' q and alpha / alpha_dot, p0 / p0_dot if b_i > 0, its
    recorded thetahat_k), and ``thetahat_(k+1) = thetahat_k + T thetahat_dot_k``.

Comparisons are bit-exact (the float64 bit patterns): the system is
deterministic and the nodes and this check call the very same kernels.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_core.communication import held_sequence
from fleet_core.controller import ZERO3
from fleet_core.layouts import DERIVED_LEAVES
from fleet_core.quantizers import COMPONENTS, StateQuantizer
from fleet_core.scenario import Scenario

#: Names of the invariants, in report order.
INVARIANTS = ("output_set", "quantizer_replay", "step_sequence", "control_law")
TITLES = {
    "output_set": "(a) every q message lies in its quantizer's output set",
    "quantizer_replay": "(b) recorded q = quantizer (fresh memory) applied to recorded eta, vbar",
    "step_sequence": "(c) no step missing or duplicated on any per-step topic",
    "control_law": "(d) controller outputs = law (20)-(26) recomputed from the inputs it may see",
    "clocks": "(clocks) every host stamps in the shore's fleet time, within the bound",
}

ETA_COMPONENTS = COMPONENTS[:3]
VBAR_COMPONENTS = COMPONENTS[3:]


@dataclass
class InvariantResult:
    """Outcome of one invariant."""

    name: str
    passed: bool
    reason: str
    #: at most a handful of concrete violations (step, follower, what, values)
    violations: list[str] = field(default_factory=list)
    #: figures of the check (counts compared, ...)
    details: dict[str, Any] = field(default_factory=dict)
    checked: bool = True

    @property
    def title(self) -> str:
        return TITLES.get(self.name, self.name)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "passed": self.passed, "checked": self.checked,
                "reason": self.reason, "violations": list(self.violations), "details": dict(self.details)}


MAX_VIOLATIONS = 5


def bits_differ(recorded: NDArray[np.float64], expected: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Element-wise "not the same float64 bit pattern" (so -0.0 != 0.0 and NaN == NaN of the same bits)."""
    a = np.ascontiguousarray(recorded, dtype=np.float64)
    b = np.ascontiguousarray(expected, dtype=np.float64)
    return np.asarray(a.view(np.uint64) != b.view(np.uint64))


def _fmt(x: float) -> str:
    return repr(float(x))


# --------------------------------------------------------------------- (a)

def check_output_set(scenario: Scenario, q_eta: NDArray[np.float64], q_vbar: NDArray[np.float64]) -> InvariantResult:
    """(a) Every recorded quantized component is a value its quantizer can output.

    Quantized signals take few distinct values, so each distinct value is tested once.
    """
    K = q_eta.shape[0]
    bad: list[str] = []
    n_bad = 0
    distinct = 0
    for i, f in enumerate(scenario.followers):
        for c in range(6):
            spec = f.quantizer[c]
            quant = spec.build()
            col = (q_eta if c < 3 else q_vbar)[:, i, c % 3]
            values, first = np.unique(col, return_index=True)
            distinct += len(values)
            for v, k in zip(values.tolist(), first.tolist()):
                if not quant.in_output_set(v):
                    count = int(np.count_nonzero(col == v))
                    n_bad += count
                    if len(bad) < MAX_VIOLATIONS:
                        topic = "q_eta" if c < 3 else "q_vbar"
                        bad.append(f"{f.name} {topic} {COMPONENTS[c]} = {_fmt(v)} (first at step {k}, "
                                   f"{count} sample(s)) is not an output of the {spec.kind} quantizer")
    details = {"samples": int(K * len(scenario.followers) * 6), "distinct_values": distinct, "violating_samples": n_bad}
    if n_bad:
        return InvariantResult("output_set", False, f"{n_bad} quantized sample(s) outside the output set", bad, details)
    return InvariantResult("output_set", True,
                           f"all {details['samples']} quantized samples are quantizer outputs "
                           f"({distinct} distinct values over the followers' components)", [], details)


# --------------------------------------------------------------------- (b)

def replay_quantizer(scenario: Scenario, eta: NDArray[np.float64], vbar: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """q(eta), q(vbar) of every follower from fresh quantizers, sample by sample: (K, N, 3) each.

    The six component quantizers of a :class:`StateQuantizer` are independent
    (each with its own memory), so each runs over its whole column at once.
    """
    K, N = eta.shape[:2]
    qe = np.empty((K, N, 3))
    qv = np.empty((K, N, 3))
    for i, f in enumerate(scenario.followers):
        parts = StateQuantizer(f.quantizer).parts
        for c in range(6):
            src, dst = (eta, qe) if c < 3 else (vbar, qv)
            dst[:, i, c % 3] = np.fromiter(map(parts[c], src[:, i, c % 3].tolist()), dtype=np.float64, count=K)
    return qe, qv


def check_quantizer_replay(scenario: Scenario, eta: NDArray[np.float64], vbar: NDArray[np.float64],
                           q_eta: NDArray[np.float64], q_vbar: NDArray[np.float64]) -> InvariantResult:
    """(b) The recorded q sequence is the quantizer with memory applied to the recorded raw states."""
    ref_e, ref_v = replay_quantizer(scenario, eta, vbar)
    names = [f.name for f in scenario.followers]
    viol: list[str] = []
    total = 0
    first: tuple[int, str] | None = None
    for topic, rec, ref, comps in (("q_eta", q_eta, ref_e, ETA_COMPONENTS), ("q_vbar", q_vbar, ref_v, VBAR_COMPONENTS)):
        diff = bits_differ(rec, ref)
        total += int(diff.sum())
        for k, i, c in np.argwhere(diff)[:MAX_VIOLATIONS].tolist():
            if first is None or k < first[0]:
                first = (k, f"{names[i]} {topic}")
            if len(viol) < MAX_VIOLATIONS:
                viol.append(f"step {k}: {names[i]} {topic} {comps[c]} recorded {_fmt(rec[k, i, c])}, "
                            f"quantizer gives {_fmt(ref[k, i, c])} (from {comps[c].split('.')[0]} = "
                            f"{_fmt((eta if topic == 'q_eta' else vbar)[k, i, c])})")
    details = {"samples": int(q_eta.size + q_vbar.size), "mismatches": total}
    if total:
        assert first is not None
        return InvariantResult("quantizer_replay", False,
                               f"{total} quantized sample(s) differ from the replayed quantizer, the first at "
                               f"step {first[0]} ({first[1]})", viol, details)
    return InvariantResult("quantizer_replay", True,
                           f"all {details['samples']} quantized samples equal the replay bit for bit "
                           f"({q_eta.shape[0]} steps, memory from a fresh quantizer)", [], details)


# --------------------------------------------------------------------- (c)

@dataclass(frozen=True)
class TopicSteps:
    """Step indices of one per-step topic as recorded, and what it should hold."""

    topic: str
    steps: NDArray[np.int64]     #: stamp // T of every message, in bag order
    off_grid: int                #: messages whose stamp is not a multiple of T
    per_step: int = 1            #: messages per step (S - 1 on sweep topics)
    plant: bool = False          #: plant state topic: holds t_0..t_K (K + 1 messages)

    def expected(self, steps: int) -> NDArray[np.int64]:
        n = steps + 1 if self.plant else steps
        return np.repeat(np.arange(n, dtype=np.int64), self.per_step)

    def valid_prefix(self) -> int:
        """Number of leading messages that follow the expected pattern 0, 1, 2, ..."""
        n = len(self.steps)
        ref = np.repeat(np.arange(n // self.per_step + 1, dtype=np.int64), self.per_step)[:n]
        bad = np.flatnonzero(self.steps != ref)
        return int(bad[0]) if len(bad) else n

    def complete_steps(self) -> int:
        """Steps this topic closes completely, up to its first defect (a plant's state t_(k+1) closes step k)."""
        full = self.valid_prefix() // self.per_step
        return max(0, full - 1) if self.plant else full

    def shortfall(self, steps: int, *, exact: bool) -> str:
        """The completeness rule of a bag, in one place: what keeps this topic from holding steps
        0..steps-1 (a plant's states t_0..t_steps) in order, once each; "" when it holds them.

        ``exact``: nothing beyond them either (a finished run); otherwise the
        beginnings of a later step (an interrupted run) may follow. The
        recording's own check, (c), and the run's verification of its bag
        (fleet_bringup.verify) both use it.
        """
        if self.off_grid:
            return f"{self.topic}: {self.off_grid} message(s) stamped off the step grid"
        want = len(self.expected(steps))
        n = len(self.steps)
        if self.valid_prefix() >= want and (not exact or n == want):
            return ""
        problem = describe_sequence_problem(self)
        return (f"{self.topic}: {n} messages, expected {want} for steps 0..{steps - 1}"
                + (f" ({problem.split(': ', 1)[1]})" if problem else ""))

    def reached_steps(self) -> int:
        """Steps this topic reaches: its highest step + 1 (a plant's state t_(k+1) closes step k)."""
        if not len(self.steps):
            return 0
        top = int(self.steps.max()) + 1
        return max(0, top - 1) if self.plant else top


def reached_steps(topics: Sequence[TopicSteps]) -> int:
    """Steps the recording reaches on its most advanced per-step topic."""
    return max((ts.reached_steps() for ts in topics), default=0)


def describe_sequence_problem(ts: TopicSteps) -> str:
    """What is wrong with a topic's stamp sequence, at its first defect."""
    n = ts.valid_prefix()
    steps = ts.steps
    if n >= len(steps):
        return ""
    got = int(steps[n])
    want = n // ts.per_step
    seen_before = bool(n and got <= int(steps[n - 1]))
    if seen_before:
        uniq, counts = np.unique(steps, return_counts=True)
        dup = uniq[counts > ts.per_step]
        what = f"duplicated step(s) {', '.join(str(int(d)) for d in dup[:5])}" if len(dup) else \
            f"step {got} out of order"
        return f"{ts.topic}: message {n} is step {got} after step {int(steps[n - 1])} ({what})"
    missing = list(range(want, min(got, want + 5)))
    return (f"{ts.topic}: message {n} is step {got}, expected step {want} "
            f"(missing step(s) {', '.join(map(str, missing))}{'...' if got > want + 5 else ''})")


def check_step_sequence(topics: Sequence[TopicSteps], *, partial_last_step_ok: bool,
                        recorder_complete: int | None = None) -> InvariantResult:
    """(c) Stamps 0..K-1 once each on every per-step topic (sample topics: states and q, 0..K).

    K is the number of steps the recording reaches (its most advanced
    topic). Every topic must hold exactly those steps, in order, once each
    (S - 1 iterates per step on the alpha sweep topics); when
    ``partial_last_step_ok`` (a truncated bag, or a run that ended before
    its planned steps) a topic may lack the last step, which the cut or the
    stop left partial.
    """
    reached = reached_steps(topics)
    viol: list[str] = []
    n_bad = 0
    for ts in topics:
        problem = ""
        if ts.off_grid:
            problem = f"{ts.topic}: {ts.off_grid} message(s) stamped off the step grid"
        elif (p := describe_sequence_problem(ts)):
            problem = p
        else:
            held = ts.complete_steps()
            short = reached - held
            if short > 0 and not (partial_last_step_ok and short == 1):
                last = held - 1 + (1 if ts.plant else 0)
                problem = (f"{ts.topic}: ends at step {last}, other per-step topics reach step "
                           f"{reached - 1 + (1 if ts.plant else 0)}: step(s) {last + 1}.."
                           f"{reached - 1 + (1 if ts.plant else 0)} missing")
        if problem:
            n_bad += 1
            if len(viol) < MAX_VIOLATIONS:
                viol.append(problem)
    steps = min((ts.complete_steps() for ts in topics), default=0)
    details: dict[str, Any] = {"topics": len(topics), "steps": steps, "reached_steps": reached, "bad_topics": n_bad}
    if recorder_complete is not None:
        details["recorder_complete_steps"] = recorder_complete
        if recorder_complete > steps:
            n_bad += 1
            viol.append(f"the recorder reported {recorder_complete} complete steps, the bag holds {steps} "
                        "complete steps")
    if n_bad:
        return InvariantResult("step_sequence", False,
                               f"{n_bad} problem(s): per-step topics with missing, duplicated or out-of-order steps",
                               viol, details)
    samples = list(dict.fromkeys(ts.topic.rsplit("/", 1)[-1] for ts in topics if ts.plant))
    sweep = [ts for ts in topics if ts.per_step > 1]
    sweep_note = (f"; {len(sweep)} alpha sweep topics {sweep[0].per_step} iterates per step" if sweep else "")
    partial = f"; the partial step {steps} is left out" if reached > steps else ""
    return InvariantResult("step_sequence", True,
                           f"all {len(topics)} per-step topics hold steps 0..{steps - 1} once each "
                           f"(the samples {', '.join(samples)} 0..{steps}{sweep_note}){partial}", [], details)


# --------------------------------------------------------------------- (d)

def _held(scenario: Scenario, kind: str, rows: list[Any]) -> list[Any]:
    """rows[k][i] (K, N, 3) as follower i's receivers held them; the rows themselves when its rule holds the
    current value (the paper's scheme: what is sent is what is held, bit for bit)."""
    rule, T = scenario.communication.rule(kind), scenario.control_period
    if rule.holds_current(T) or not rows:
        return rows
    cols = [held_sequence(rule, T, [row[i] for row in rows]) for i in range(len(rows[0]))]
    return [list(r) for r in zip(*cols)]


def _held_leader(scenario: Scenario, kind: str, rows: list[Any]) -> list[Any]:
    """rows[k] (K, 3) of the leader as the followers held them."""
    rule, T = scenario.communication.rule(kind), scenario.control_period
    return rows if rule.holds_current(T) else held_sequence(rule, T, rows)


def recompute_control(scenario: Scenario, series: Mapping[str, NDArray[np.float64]], *, sweeps: int = 1,
                      alpha_sweep: Mapping[int, NDArray[np.float64]] | None = None,
                      alpha_dot_sweep: Mapping[int, NDArray[np.float64]] | None = None,
                      ) -> dict[str, NDArray[np.float64]]:
    """Each controller's outputs from the recorded inputs it was allowed to see.

    Controller i gets: its own q(eta_i), q(vbar_i); for each in-neighbour k
    their q(eta_k), q(vbar_k) and the alpha_k, alpha_dot_k they published
    (the final ones on an acyclic graph; on a graph with cycles, for sweep s
    the neighbours' recorded iterate s - 1, zero for s = 1); p0, p0_dot only
    when b_i > 0; its recorded thetahat_k. Returns e1, alpha, alpha_dot, e2,
    tau (K, N, 3), thetahat_dot, kappa (K, N) and, with sweeps > 1,
    ``alpha_sweep`` / ``alpha_dot_sweep`` (K, N, S-1, 3).

    A run that did not publish thetahat (``publish_derived: false``) has no
    ``thetahat`` in ``series``: it is then rebuilt as the controller steps it,
    thetahat_0 from the scenario and thetahat_(k+1) = thetahat_k + T
    thetahat_dot_k (the same operations, so the same bits), and returned too.
    """
    qe = series["q_eta"]
    K, N = qe.shape[:2]
    graph = scenario.graph
    laws = [scenario.law(i) for i in range(N)]
    nbrs = [[k for k, _ in graph.in_neighbours(i)] for i in range(N)]
    leader = [float(graph.b[i]) > 0.0 for i in range(N)]
    T = scenario.control_period
    # what the receivers held of each sender's values under the run's communication policy (each
    # controller replayed its senders' rules: fleet_core.communication)
    qe_l = _held(scenario, "q_eta", qe.tolist())
    qv_l = _held(scenario, "q_vbar", series["q_vbar"].tolist())
    # own_q current: each controller's own q as the quantizer gave it (on board), its neighbours' as held
    own_current = scenario.communication.own_q == "current"
    own_qe_l = qe.tolist() if own_current else qe_l
    own_qv_l = series["q_vbar"].tolist() if own_current else qv_l
    al_l = _held(scenario, "alpha", series["alpha"].tolist())
    ald_l = _held(scenario, "alpha_dot", series["alpha_dot"].tolist())
    rebuild = "thetahat" not in series
    th_now = [f.thetahat0 for f in scenario.followers]  # the thetahat chain, when it is rebuilt
    th_l = series["thetahat"].tolist() if not rebuild else []
    out_th = array("d")
    p0_l = _held_leader(scenario, "p0", series["p0"].tolist())
    p0d_l = _held_leader(scenario, "p0_dot", series["p0_dot"].tolist())
    cyclic = sweeps > 1
    if cyclic:
        assert alpha_sweep is not None and alpha_dot_sweep is not None
        sw_l = {i: alpha_sweep[i].tolist() for i in range(N)}
        swd_l = {i: alpha_dot_sweep[i].tolist() for i in range(N)}
    # outputs as flat float64 buffers (one C double per value), as the simulator records them
    out_e1, out_al, out_ald, out_e2, out_tau = (array("d") for _ in range(5))
    out_thk = array("d")  # thetahat_dot, kappa
    out_sw, out_swd = array("d"), array("d")
    put_e1, put_al, put_ald, put_e2, put_tau = (a.extend for a in (out_e1, out_al, out_ald, out_e2, out_tau))
    put_thk = out_thk.extend
    no_nbrs: list[Any] = []
    zero_nbrs = [[(ZERO3, ZERO3)] * len(nb) for nb in nbrs]
    plan = [(i, laws[i], nbrs[i], leader[i], zero_nbrs[i]) for i in range(N)]
    for k in range(K):
        qk = qe_l[k]
        vk = qv_l[k]
        own_qk = own_qe_l[k]
        own_vk = own_qv_l[k]
        alk = al_l[k]
        aldk = ald_l[k]
        if rebuild:
            thk = list(th_now)
            out_th.extend(thk)
        else:
            thk = th_l[k]
        for i, law, nb, lead, znb in plan:
            qe_i = own_qk[i]
            qv_i = own_vk[i]
            nq = [(qk[j], vk[j]) for j in nb] if nb else no_nbrs
            if lead:
                e1, e1d = law.tracking_errors(qe_i, qv_i, nq, p0_l[k], p0d_l[k])
            else:
                e1, e1d = law.tracking_errors(qe_i, qv_i, nq, ZERO3, ZERO3)
            if cyclic:
                for s in range(1, sweeps + 1):
                    nbr = znb if s == 1 else [(sw_l[j][k][s - 2], swd_l[j][k][s - 2]) for j in nb]
                    alpha, alpha_dot = law.virtual_control(e1, e1d, nbr)
                    if s < sweeps:
                        out_sw.extend(alpha)
                        out_swd.extend(alpha_dot)
            else:
                alpha, alpha_dot = law.virtual_control(e1, e1d, [(alk[j], aldk[j]) for j in nb] if nb else no_nbrs)
            out = law.control(qe_i, qv_i, e1, alpha, alpha_dot, thk[i])
            put_e1(e1)
            put_al(alpha)
            put_ald(alpha_dot)
            put_e2(out.e2)
            put_tau(out.tau)
            put_thk((out.thetahat_dot, out.kappa))
            if rebuild:
                th_now[i] = thk[i] + T * out.thetahat_dot  # explicit Euler, as vessel_controller steps it

    def vec(x: array[float], *shape: int) -> NDArray[np.float64]:
        return np.frombuffer(x, dtype=np.float64).reshape(*shape) if len(x) else np.zeros(shape)

    thk_arr = vec(out_thk, K, N, 2)
    res = {"e1": vec(out_e1, K, N, 3), "alpha": vec(out_al, K, N, 3), "alpha_dot": vec(out_ald, K, N, 3),
           "e2": vec(out_e2, K, N, 3), "tau": vec(out_tau, K, N, 3),
           "thetahat_dot": np.ascontiguousarray(thk_arr[:, :, 0]), "kappa": np.ascontiguousarray(thk_arr[:, :, 1])}
    if rebuild:
        res["thetahat"] = vec(out_th, K, N)
    if cyclic:
        res["alpha_sweep"] = vec(out_sw, K, N, sweeps - 1, 3)
        res["alpha_dot_sweep"] = vec(out_swd, K, N, sweeps - 1, 3)
    return res


#: recomputed output -> recorded topic leaf it is compared with
CONTROL_OUTPUTS = (("e1", "e1"), ("alpha", "alpha"), ("alpha_dot", "alpha_dot"), ("e2", "e2"), ("tau", "tau"),
                   ("thetahat_dot", "thetahat.y"), ("kappa", "thetahat.z"))


def check_control_law(scenario: Scenario, series: Mapping[str, NDArray[np.float64]], *, sweeps: int = 1,
                      alpha_sweep: Mapping[int, NDArray[np.float64]] | None = None,
                      alpha_dot_sweep: Mapping[int, NDArray[np.float64]] | None = None,
                      derived: Mapping[str, NDArray[np.float64]] | None = None) -> InvariantResult:
    """(d) Controller outputs equal the law recomputed offline, and thetahat follows explicit Euler.

    ``derived``: the law's outputs recomputed already (:func:`recompute_control`) for a run that did not
    publish e1, e2 and thetahat; then the recorded outputs (tau, alpha, alpha_dot and the sweeps) are
    compared with it, and the derived ones, which are that recomputation, are not compared with themselves.
    """
    names = [f.name for f in scenario.followers]
    K, N = series["q_eta"].shape[:2]
    ref = derived if derived is not None else recompute_control(
        scenario, series, sweeps=sweeps, alpha_sweep=alpha_sweep, alpha_dot_sweep=alpha_dot_sweep)
    viol: list[str] = []
    counts: dict[str, int] = {}
    firsts: list[tuple[int, str]] = []

    def compare(label: str, topic: str, rec: NDArray[np.float64], exp: NDArray[np.float64]) -> None:
        diff = bits_differ(rec, exp)
        n = int(diff.sum())
        counts[label] = n
        if not n:
            return
        idx = np.argwhere(diff)
        k, i = int(idx[0][0]), int(idx[0][1])
        firsts.append((k, f"{names[i]} {label}"))
        maxdiff = float(np.max(np.abs(rec[diff] - exp[diff])))
        for row in idx[:2].tolist():
            kk, ii = row[0], row[1]
            rest = tuple(row[2:])
            sub = f"[{','.join(map(str, rest))}]" if rest else ""
            if len(viol) < MAX_VIOLATIONS:
                viol.append(f"step {kk}: {names[ii]} {topic}{sub} recorded {_fmt(rec[tuple(row)])}, "
                            f"law gives {_fmt(exp[tuple(row)])} ({n} sample(s) differ, max |diff| {maxdiff:.3g})")

    outputs = CONTROL_OUTPUTS if derived is None else [(k, leaf) for k, leaf in CONTROL_OUTPUTS
                                                       if leaf.split(".")[0] not in DERIVED_LEAVES]
    for key, leaf in outputs:
        compare(key, leaf, series[key], ref[key])
    if sweeps > 1:
        assert alpha_sweep is not None and alpha_dot_sweep is not None
        compare("alpha_sweep", "alpha_sweep", np.stack([alpha_sweep[i] for i in range(N)], axis=1), ref["alpha_sweep"])
        compare("alpha_dot_sweep", "alpha_dot_sweep", np.stack([alpha_dot_sweep[i] for i in range(N)], axis=1),
                ref["alpha_dot_sweep"])
    # thetahat: initial value, then thetahat_(k+1) = thetahat_k + T thetahat_dot_k (explicit Euler)
    th = series["thetahat"]
    thd = series["thetahat_dot"]
    T = scenario.control_period
    th0 = np.array([f.thetahat0 for f in scenario.followers], dtype=np.float64)
    # a derived thetahat chain is the recomputation's own: there is nothing recorded to compare it with
    K_th = K if derived is None else 0
    if K_th:
        compare("thetahat(0)", "thetahat.x", th[:1], th0[None, :])
    if K_th > 1:
        diff = bits_differ(th[1:], th[:-1] + T * thd[:-1])
        n = int(diff.sum())
        counts["thetahat_update"] = n
        if n:
            k, i = (int(x) for x in np.argwhere(diff)[0])
            firsts.append((k + 1, f"{names[i]} thetahat"))
            if len(viol) < MAX_VIOLATIONS:
                viol.append(f"step {k + 1}: {names[i]} thetahat recorded {_fmt(th[k + 1, i])}, thetahat_k + T "
                            f"thetahat_dot_k = {_fmt(th[k, i] + T * thd[k, i])} ({n} step(s) differ)")
    total = sum(counts.values())
    details = {"steps": K, "followers": N, "mismatches": counts, "sweeps": sweeps}
    if total:
        firsts.sort()
        what = sorted({label.split(" ", 1)[1] for _, label in firsts})
        return InvariantResult("control_law", False,
                               f"{total} recorded value(s) differ from the recomputed law ({', '.join(what)}); "
                               f"first at step {firsts[0][0]} ({firsts[0][1]})", viol, details)
    sweep_note = f" and the {sweeps - 1} alpha sweep iterates per step" if sweeps > 1 else ""
    if derived is not None:
        return InvariantResult("control_law", True,
                               f"tau, alpha, alpha_dot{sweep_note} of {N} controllers over {K} steps equal the law "
                               "recomputed bit for bit, with thetahat stepped from thetahat_0 by the Euler update "
                               "(e1, e2, thetahat were not published: derived by this recomputation)", [], details)
    return InvariantResult("control_law", True,
                           f"tau, alpha, alpha_dot, e1, e2, thetahat_dot, kappa{sweep_note} of {N} controllers over "
                           f"{K} steps equal the recomputed law bit for bit; thetahat follows thetahat_0 and the "
                           "Euler update", [], details)


def not_checked(name: str, reason: str) -> InvariantResult:
    """An invariant that could not be evaluated (counts as a failure)."""
    return InvariantResult(name, False, reason, [], {}, checked=False)

"""Invariant (d) of a lockstep recording: every controller output is the law recomputed from its inputs.

``control_law``: each controller's alpha, alpha_dot, e1, e2, tau,
thetahat_dot, kappa equal eqs. (20)-(26) recomputed offline from the recorded
inputs that controller was allowed to see (its own q, its in-neighbours' q
and alpha / alpha_dot, p0 / p0_dot if b_i > 0, its recorded thetahat_k), and
``thetahat_(k+1) = thetahat_k + T thetahat_dot_k``. Bit-exact: the nodes and
this check call the very same kernels (fleet_core.controller).
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_core.communication import held_sequence
from fleet_core.controller import ZERO3
from fleet_core.layouts import DERIVED_LEAVES
from fleet_core.scenario import Scenario

from .invariants import MAX_VIOLATIONS, InvariantResult, bits_differ, fmt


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
                viol.append(f"step {kk}: {names[ii]} {topic}{sub} recorded {fmt(rec[tuple(row)])}, "
                            f"law gives {fmt(exp[tuple(row)])} ({n} sample(s) differ, max |diff| {maxdiff:.3g})")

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
                viol.append(f"step {k + 1}: {names[i]} thetahat recorded {fmt(th[k + 1, i])}, thetahat_k + T "
                            f"thetahat_dot_k = {fmt(th[k, i] + T * thd[k, i])} ({n} step(s) differ)")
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

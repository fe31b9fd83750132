"""Figures of merit of a run, shared by the in-process report and the bag check.

All functions take plain arrays so they serve a simulation result and a
recorded bag alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

#: Default start of the steady-state window [s] (after the transient).
DEFAULT_WINDOW_START = 50.0


def tracking_error(eta: NDArray[np.float64], p0: NDArray[np.float64]) -> NDArray[np.float64]:
    """|p_i - p0| over time (eq. 19 with p_i = eta_i): shape (K, N) from (K, N, 3) and (K, 3)."""
    return np.asarray(np.linalg.norm(eta - p0[:, None, :], axis=2))


def quantizer_changes(q: NDArray[np.float64]) -> NDArray[np.int64]:
    """Number of output changes per follower and component: (K, N, 3) -> (N, 3)."""
    if q.shape[0] < 2:
        return np.zeros(q.shape[1:], dtype=np.int64)
    return np.asarray(np.count_nonzero(np.diff(q, axis=0) != 0.0, axis=0), dtype=np.int64)


@dataclass(frozen=True)
class FollowerMetrics:
    """Per-follower figures of a run."""

    name: str
    rms_tracking_error: float
    max_tracking_error: float
    final_thetahat: float
    theta: float | None
    peak_abs_tau: tuple[float, float, float]
    q_eta_changes_per_s: tuple[float, float, float]
    q_vbar_changes_per_s: tuple[float, float, float]
    q_eta_changes: tuple[int, int, int]
    q_vbar_changes: tuple[int, int, int]


class MetricsAccumulator:
    """The figures of :func:`run_metrics`, from a run given in consecutive blocks of rows.

    What a long run needs of its series is a few sums, maxima and counts per
    follower, so the in-process simulator can hand its series over block by
    block (``simulate(keep=False, on_block=...)``) and keep none of them: a
    hundred followers over the paper horizon in tens of megabytes instead of
    hundreds. :func:`run_metrics` is one block of the whole run. The RMS of a
    run given in several blocks adds one NumPy sum per block, so it may differ
    from the one-block figure in the last bits.
    """

    def __init__(self, followers: int, period: float, window_start: float = DEFAULT_WINDOW_START) -> None:
        n = followers
        self.period = period
        self.window_start = window_start
        self.rows = 0
        # per follower: [over t >= window_start, over every t] (the latter when the window is empty)
        self._sq = [np.zeros(n), np.zeros(n)]
        self._max = [np.full(n, -np.inf), np.full(n, -np.inf)]
        self._count = [0, 0]
        self._thetahat_last = np.full(n, np.nan)
        self._peak_tau = np.zeros((n, 3))
        self._ce = np.zeros((n, 3), dtype=np.int64)
        self._cv = np.zeros((n, 3), dtype=np.int64)
        self._q_last: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def add(self, t: NDArray[np.float64], eta: NDArray[np.float64], p0: NDArray[np.float64],
            thetahat: NDArray[np.float64], tau: NDArray[np.float64], q_eta: NDArray[np.float64],
            q_vbar: NDArray[np.float64]) -> None:
        """The next rows of the run: t (k,), eta, tau, q_eta, q_vbar (k, N, 3), p0 (k, 3), thetahat (k, N)."""
        if len(t) == 0:
            return
        err = tracking_error(eta, p0)
        for which, mask in enumerate((t >= self.window_start, None)):
            e_all = err if mask is None else err[mask]
            if len(e_all) == 0:
                continue
            self._count[which] += len(e_all)
            for i in range(err.shape[1]):
                e = e_all[:, i]  # one contiguous copy per follower: the sum np.mean would take
                self._sq[which][i] += float(np.sum(e * e))
            self._max[which] = np.maximum(self._max[which], e_all.max(axis=0))
        self._thetahat_last = np.array(thetahat[-1], dtype=np.float64)
        self._peak_tau = np.maximum(self._peak_tau, np.abs(tau).max(axis=0))
        if self._q_last is not None:  # the change between the previous block's last row and this one's first
            self._ce += q_eta[0] != self._q_last[0]
            self._cv += q_vbar[0] != self._q_last[1]
        self._ce += quantizer_changes(q_eta)
        self._cv += quantizer_changes(q_vbar)
        self._q_last = (np.array(q_eta[-1]), np.array(q_vbar[-1]))
        self.rows += len(t)

    def result(self, names: Sequence[str], theta: Sequence[float] | None = None) -> list[FollowerMetrics]:
        """The figures of the rows added so far, one entry per follower in ``names``."""
        which = 0 if self._count[0] else 1
        count, sq, mx = self._count[which], self._sq[which], self._max[which]
        span = self.rows * self.period
        ce, cv = self._ce, self._cv
        out = []
        for i, name in enumerate(names):
            out.append(FollowerMetrics(
                name=name,
                rms_tracking_error=float(np.sqrt(sq[i] / count)),
                max_tracking_error=float(mx[i]),
                final_thetahat=float(self._thetahat_last[i]),
                theta=None if theta is None else float(theta[i]),
                peak_abs_tau=tuple(float(x) for x in self._peak_tau[i]),  # type: ignore[arg-type]
                q_eta_changes_per_s=tuple(float(x) / span for x in ce[i]),  # type: ignore[arg-type]
                q_vbar_changes_per_s=tuple(float(x) / span for x in cv[i]),  # type: ignore[arg-type]
                q_eta_changes=tuple(int(x) for x in ce[i]),  # type: ignore[arg-type]
                q_vbar_changes=tuple(int(x) for x in cv[i]),  # type: ignore[arg-type]
            ))
        return out


def run_metrics(
    names: Sequence[str], t: NDArray[np.float64], eta: NDArray[np.float64], p0: NDArray[np.float64],
    thetahat: NDArray[np.float64], tau: NDArray[np.float64], q_eta: NDArray[np.float64],
    q_vbar: NDArray[np.float64], period: float, *, theta: Sequence[float] | None = None,
    window_start: float = DEFAULT_WINDOW_START,
) -> list[FollowerMetrics]:
    """RMS and max of |p_i - p0| over t >= window_start (every t if none is), final thetahat,
    peak |tau|, and quantizer output changes (total and per second of run time K T)."""
    acc = MetricsAccumulator(len(names), period, window_start)
    acc.add(t, eta, p0, thetahat, tau, q_eta, q_vbar)
    return acc.result(names, theta)


def metrics_table(metrics: Sequence[FollowerMetrics], window_start: float = DEFAULT_WINDOW_START) -> str:
    """A Markdown table of the figures, one row per follower."""
    lines = [
        f"| follower | RMS \\|p-p0\\| (t>={window_start:g} s) | max \\|p-p0\\| | final thetahat (theta) "
        "| peak abs tau | q(eta) changes/s (x, y, psi) | q(vbar) changes/s (x, y, r) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in metrics:
        th = f"{m.final_thetahat:.4f}" + (f" ({m.theta:g})" if m.theta is not None else "")
        lines.append(
            f"| {m.name} | {m.rms_tracking_error:.4g} | {m.max_tracking_error:.4g} | {th} | "
            + ", ".join(f"{x:.3g}" for x in m.peak_abs_tau) + " | "
            + ", ".join(f"{x:.3g}" for x in m.q_eta_changes_per_s) + " | "
            + ", ".join(f"{x:.3g}" for x in m.q_vbar_changes_per_s) + " |"
        )
    return "\n".join(lines)


def metrics_dict(metrics: Sequence[FollowerMetrics]) -> list[dict[str, object]]:
    return [asdict(m) for m in metrics]


def message_rates(messages: Mapping[str, NDArray[np.int64]], span: float) -> list[dict[str, float]]:
    """Messages per second of run time each follower sent, per kind (fleet_core.communication.TOPIC_KINDS)
    and in all (``"all"``), from a run's message counts ``{kind: (N,)}`` over ``span`` seconds."""
    kinds = list(messages)
    n = len(next(iter(messages.values()))) if messages else 0
    out = []
    for i in range(n):
        rates = {kind: float(messages[kind][i]) / span for kind in kinds}
        out.append({**rates, "all": sum(rates.values())})
    return out


def messages_table(names: Sequence[str], rates: Sequence[Mapping[str, float]], policy: str) -> str:
    """A Markdown table of :func:`message_rates`, one row per follower."""
    kinds = [k for k in (rates[0] if rates else {}) if k != "all"]
    lines = [f"messages per second each follower sent ({policy} policy, heartbeats included):", "",
             "| follower | " + " | ".join(kinds) + " | all |", "|---|" + "---|" * (len(kinds) + 1)]
    for name, r in zip(names, rates):
        lines.append(f"| {name} | " + " | ".join(f"{r[k]:.3g}" for k in kinds) + f" | {r['all']:.3g} |")
    return "\n".join(lines)

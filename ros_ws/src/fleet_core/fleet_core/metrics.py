"""Figures of merit of a run, shared by the in-process report and the bag check.

All functions take plain arrays so they serve a simulation result and a
recorded bag alike.
"""

from __future__ import annotations

from collections.abc import Sequence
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


def run_metrics(
    names: Sequence[str], t: NDArray[np.float64], eta: NDArray[np.float64], p0: NDArray[np.float64],
    thetahat: NDArray[np.float64], tau: NDArray[np.float64], q_eta: NDArray[np.float64],
    q_vbar: NDArray[np.float64], period: float, *, theta: Sequence[float] | None = None,
    window_start: float = DEFAULT_WINDOW_START,
) -> list[FollowerMetrics]:
    """RMS and max of |p_i - p0| over t >= window_start, final thetahat, peak |tau|,
    and quantizer output changes (total and per second of run time K T)."""
    err = tracking_error(eta, p0)
    mask = t >= window_start
    if not np.any(mask):
        mask = np.ones_like(t, dtype=bool)
    span = len(t) * period
    ce, cv = quantizer_changes(q_eta), quantizer_changes(q_vbar)
    out = []
    for i, name in enumerate(names):
        e = err[mask, i]
        out.append(FollowerMetrics(
            name=name,
            rms_tracking_error=float(np.sqrt(np.mean(e * e))),
            max_tracking_error=float(e.max()),
            final_thetahat=float(thetahat[-1, i]),
            theta=None if theta is None else float(theta[i]),
            peak_abs_tau=tuple(float(x) for x in np.abs(tau[:, i, :]).max(axis=0)),  # type: ignore[arg-type]
            q_eta_changes_per_s=tuple(float(x) / span for x in ce[i]),  # type: ignore[arg-type]
            q_vbar_changes_per_s=tuple(float(x) / span for x in cv[i]),  # type: ignore[arg-type]
            q_eta_changes=tuple(int(x) for x in ce[i]),  # type: ignore[arg-type]
            q_vbar_changes=tuple(int(x) for x in cv[i]),  # type: ignore[arg-type]
        ))
    return out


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

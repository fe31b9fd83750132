"""PNG figures of a run, the counterparts of the paper's Figures 5-13.

Works on anything with ``series`` (SimulationResult layout), ``t`` and
``scenario``: a recorded run (:class:`fleet_analysis.check.RecordedRun`) or
an in-process :class:`fleet_core.simulator.SimulationResult`.

* Fig. 5: tracking error p_i - p0 (3 components) and estimation error thetahat_i - theta_i, per follower;
* Fig. 6: control input tau_i per follower;
* Figs. 7-9: eta_i with q(eta_i), one figure per follower;
* Figs. 10-12: vbar_i with q(vbar_i), one figure per follower;
* Fig. 13: X-Y trajectories of the leader and the followers.

With N followers the per-follower figures are numbered on (7..6+N, 7+N..6+2N,
then the trajectories), which is the paper's numbering for N = 3.
Matplotlib runs on the Agg backend; nothing is shown on screen.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


class RunLike(Protocol):
    series: dict[str, NDArray[np.float64]]
    t: NDArray[np.float64]
    scenario: Any


@dataclass(frozen=True)
class FigureInfo:
    number: int
    path: Path
    title: str

    @property
    def name(self) -> str:
        return self.path.name


DPI = 110
ETA_LABELS = ("x [m]", "y [m]", r"$\psi$ [rad]")
VBAR_LABELS = (r"$\bar v_1$ = $\dot x$ [m/s]", r"$\bar v_2$ = $\dot y$ [m/s]", "r [rad/s]")
ERR_LABELS = (r"$x_i - p_{0,1}$", r"$y_i - p_{0,2}$", r"$\psi_i - p_{0,3}$")
TAU_LABELS = ("surge force [N]", "sway force [N]", "yaw moment [N m]")
#: clip the initial transient out of the y range only for runs at least this long (samples)
CLIP_MIN_SAMPLES = 5000
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.35, "lines.linewidth": 1.0,
                         "path.simplify": True, "agg.path.chunksize": 20000, "legend.fontsize": 8})
    return plt


def _zoom_window(t: NDArray[np.float64]) -> tuple[float, float]:
    """A short window after the transient where the quantizer's staircase is visible."""
    if len(t) < 2:
        return (0.0, 1.0)
    span = float(t[-1] - t[0])
    width = min(5.0, span / 5.0)
    start = t[0] + 0.5 * span - 0.5 * width
    return (float(start), float(start + width))


def _clip_transient(ax: Any, values: NDArray[np.float64]) -> None:
    """Clip the y range to the steady part when the initial transient would flatten it, and say so."""
    n = len(values)
    if n < CLIP_MIN_SAMPLES:  # short runs are mostly transient: show everything
        return
    steady = values[n // 10:]
    lo, hi = float(np.min(steady)), float(np.max(steady))
    flo, fhi = float(np.min(values)), float(np.max(values))
    span = max(hi - lo, 1e-12)
    if (fhi - flo) > 3 * span:
        pad = 0.15 * span
        ax.set_ylim(lo - pad, hi + pad)
        ax.text(0.01, 0.02, f"y clipped; initial transient spans {flo:.3g}..{fhi:.3g}", transform=ax.transAxes,
                fontsize=7, color="0.3")


def _state_figure(plt: Any, t: NDArray[np.float64], raw: NDArray[np.float64], q: NDArray[np.float64],
                  labels: tuple[str, ...], raw_name: str, q_name: str, title: str, path: Path) -> None:
    """Three rows (components) of a raw state and its quantized value; right column: a zoom on each."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 7.5), squeeze=False, constrained_layout=True,
                             gridspec_kw={"width_ratios": (3, 1)})
    z0, z1 = _zoom_window(t)
    zmask = (t >= z0) & (t <= z1)
    for c in range(3):
        ax = axes[c][0]
        ax.plot(t, raw[:, c], color="tab:blue", lw=1.0, label=raw_name)
        ax.plot(t, q[:, c], color="tab:red", lw=0.9, ls="--", drawstyle="steps-post", label=q_name)
        ax.set_ylabel(labels[c])
        _clip_transient(ax, raw[:, c])
        if c == 0:
            ax.legend(loc="upper right", ncol=2)
        zx = axes[c][1]
        if np.count_nonzero(zmask) > 2:
            zx.plot(t[zmask], raw[zmask, c], color="tab:blue", lw=1.2)
            zx.plot(t[zmask], q[zmask, c], color="tab:red", lw=1.2, drawstyle="steps-post")
        if c == 0:
            zx.set_title(f"zoom: t = {z0:.4g}..{z1:.4g} s", fontsize=8)
    axes[-1][0].set_xlabel("t [s]")
    axes[-1][1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def make_figures(run: RunLike, out_dir: Path | str) -> list[FigureInfo]:
    """Write the PNGs of Figs. 5-13 into ``out_dir``; returns what was written, in figure order."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = run.series
    t = np.asarray(run.t, dtype=np.float64)
    sc = run.scenario
    names = [f.name for f in sc.followers]
    N = len(names)
    figs: list[FigureInfo] = []
    eta, p0 = s["eta"], s["p0"]

    # Fig. 5: tracking error components and estimation error
    path = out / "fig05_tracking_error.png"
    fig, axes = plt.subplots(N, 2, figsize=(11, 2.6 * N + 0.6), sharex=True, squeeze=False,
                             constrained_layout=True)
    err = eta - p0[:, None, :]
    for i, name in enumerate(names):
        ax = axes[i][0]
        for c in range(3):
            ax.plot(t, err[:, i, c], color=COLORS[c], label=ERR_LABELS[c].replace("_i", f"_{i + 1}"))
        ax.set_ylabel(f"{name}\n$p_i - p_0$")
        ax.legend(loc="upper right", ncol=3)
        lim = float(np.max(np.abs(err[len(t) // 10:, i, :]))) if len(t) >= CLIP_MIN_SAMPLES else 0.0
        if lim > 0:  # the transient would flatten the steady state: clip, say so
            full = float(np.max(np.abs(err[:, i, :])))
            if full > 4 * lim:
                ax.set_ylim(-1.3 * lim, 1.3 * lim)
                ax.set_title(f"(y clipped; initial transient up to {full:.3g})", fontsize=7, loc="left")
        ax = axes[i][1]
        theta = float(sc.followers[i].theta)
        ax.plot(t, s["thetahat"][:, i] - theta, color="tab:purple")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(rf"$\hat\theta_{i + 1} - \theta_{i + 1}$  ($\theta_{i + 1}$ = {theta:g})")
    axes[-1][0].set_xlabel("t [s]")
    axes[-1][1].set_xlabel("t [s]")
    axes[0][0].set_title("tracking error $p_i - p_0$ (x [m], y [m], $\\psi$ [rad])")
    axes[0][1].set_title("estimation error of $\\theta_i$")
    fig.suptitle("Fig. 5: tracking error and estimation error of every follower")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    figs.append(FigureInfo(5, path, "Tracking error p_i - p0 and estimation error thetahat_i - theta_i"))

    # Fig. 6: control inputs
    path = out / "fig06_tau.png"
    tau = s["tau"]
    fig, axes = plt.subplots(N, 3, figsize=(12, 2.4 * N + 0.6), sharex=True, squeeze=False, constrained_layout=True)
    for i, name in enumerate(names):
        for c in range(3):
            ax = axes[i][c]
            ax.plot(t, tau[:, i, c], color=COLORS[i % len(COLORS)], lw=0.8)
            _clip_transient(ax, tau[:, i, c])
            if i == 0:
                ax.set_title(TAU_LABELS[c])
            if c == 0:
                ax.set_ylabel(name)
    for c in range(3):
        axes[-1][c].set_xlabel("t [s]")
    fig.suptitle(r"Fig. 6: control input $\tau_i$ of every follower")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    figs.append(FigureInfo(6, path, "Control input tau_i (surge, sway, yaw)"))

    # Figs. 7..: eta with q(eta); then vbar with q(vbar)
    number = 7
    for i, name in enumerate(names):
        path = out / f"fig{number:02d}_eta_{name}.png"
        _state_figure(plt, t, eta[:, i, :], s["q_eta"][:, i, :], ETA_LABELS, rf"$\eta_{i + 1}$",
                      rf"$q(\eta_{i + 1})$", f"Fig. {number}: state $\\eta_{i + 1}$ and quantized $q(\\eta_{i + 1})$ "
                      f"of {name}", path)
        figs.append(FigureInfo(number, path, f"eta and q(eta) of {name}"))
        number += 1
    for i, name in enumerate(names):
        path = out / f"fig{number:02d}_vbar_{name}.png"
        _state_figure(plt, t, s["vbar"][:, i, :], s["q_vbar"][:, i, :], VBAR_LABELS, rf"$\bar v_{i + 1}$",
                      rf"$q(\bar v_{i + 1})$", f"Fig. {number}: Earth-frame velocity $\\bar v_{i + 1}$ and quantized "
                      f"$q(\\bar v_{i + 1})$ of {name}", path)
        figs.append(FigureInfo(number, path, f"vbar and q(vbar) of {name}"))
        number += 1

    # Fig. 13: X-Y trajectories
    path = out / f"fig{number:02d}_trajectories.png"
    fig, ax = plt.subplots(figsize=(7.5, 7), constrained_layout=True)
    ax.plot(p0[:, 0], p0[:, 1], color="k", lw=2.2, label="leader $p_0$")
    for i, name in enumerate(names):
        ax.plot(eta[:, i, 0], eta[:, i, 1], color=COLORS[i % len(COLORS)], lw=1.0, ls="--", label=name)
        ax.plot(eta[0, i, 0], eta[0, i, 1], "o", color=COLORS[i % len(COLORS)], ms=5)
    if len(p0):
        ax.plot(p0[0, 0], p0[0, 1], "s", color="k", ms=5, label="start")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    ax.set_title(f"Fig. {number}: tracking trajectories in the X-Y plane (t = 0..{t[-1] if len(t) else 0:.4g} s)")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    figs.append(FigureInfo(number, path, "X-Y trajectories of the leader and the followers"))
    return figs

#!/usr/bin/env python3
"""Benchmark of the in-process simulator (fleet_core, no ROS).

Runs a scenario (default: the paper example, full horizon, 31,416 steps)
several times in-process and prints, per run and as the best of them:
control steps per second, wall time, CPU time, and the real-time factor
(simulated seconds / wall seconds). Other processes on the machine slow the
wall clock down; the CPU time and the best run are the steadier figures.

``--compare-dop853`` also runs the scenario with quantization switched off
(every quantizer ``identity``) twice, with fixed-step RK4 (``--substeps``,
default 1) and with scipy's DOP853 at ``--rtol`` (default 1e-10), and prints
the largest absolute difference of eta and v between the two over the whole
run: the error of the fixed-step integrator against the reference
(INTERPRETATION section 6). DOP853 is slow: expect minutes for the full horizon.

    python3 benchmarks/bench_core.py                    # timing, 3 runs
    python3 benchmarks/bench_core.py --compare-dop853   # + RK4 vs DOP853
    python3 benchmarks/bench_core.py --figures --repeat 1  # + RMS/max |p-p0|, thetahat, q changes/s
    python3 benchmarks/bench_core.py --lanes on         # followers as NumPy lanes (same bits)
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

import numpy as np
import yaml

from fleet_core.metrics import metrics_table, run_metrics
from fleet_core.scenario import Scenario, parse_scenario
from fleet_core.simulator import SimulationResult, simulate


def _load_document(path: Path) -> dict[str, Any]:
    with open(path, encoding="utf-8") as fh:
        document: dict[str, Any] = yaml.safe_load(fh)
    return document


def _unquantized(document: dict[str, Any], integrator: dict[str, Any]) -> Scenario:
    """The scenario with every quantizer ``identity`` and the given integrator."""
    doc = copy.deepcopy(document)
    doc["quantizer"] = {"kind": "identity"}
    for f in doc.get("followers", []):
        f.pop("quantizer", None)
    doc["integrator"] = integrator
    return parse_scenario(doc, source=f"{doc.get('name')} (identity quantizers, {integrator})")


def _timed(scenario: Scenario, steps: int | None,
           lanes: bool | None = None) -> tuple[float, float, SimulationResult]:
    t0, c0 = time.perf_counter(), time.process_time()
    result = simulate(scenario, steps=steps, lanes=lanes)
    return time.perf_counter() - t0, time.process_time() - c0, result


def figures(result: SimulationResult, window_start: float) -> None:
    """Per follower over t >= window_start: RMS and max |p_i - p0|, final thetahat,
    quantizer output changes per second (changes / (K T)) per component."""
    r = result
    sc = r.scenario
    ms = run_metrics(
        [f.name for f in sc.followers], r.t, r["eta"], r["p0"], r["thetahat"], r["tau"],
        r["q_eta"], r["q_vbar"], sc.control_period,
        theta=[f.theta for f in sc.followers], window_start=window_start,
    )
    t = r.t
    print(f"\nfigures of the run, window t in [{window_start:g}, {t[-1]:.2f}] s "
          f"({int(np.count_nonzero(t >= window_start))} samples):")
    for m in ms:
        print(f"  {m.name}: RMS |p-p0| {m.rms_tracking_error:.6g}, max |p-p0| {m.max_tracking_error:.6g}, "
              f"final thetahat {m.final_thetahat:.6f} (theta {m.theta:g})")
        print("    q(eta) changes/s (x, y, psi): " + ", ".join(f"{x:.4g}" for x in m.q_eta_changes_per_s)
              + "   q(vbar) changes/s (x, y, r): " + ", ".join(f"{x:.4g}" for x in m.q_vbar_changes_per_s))
        print(f"    q(eta) changes (total): {m.q_eta_changes}   q(vbar) changes (total): {m.q_vbar_changes}")
    print()
    print(metrics_table(ms, window_start))


def bench(scenario: Scenario, steps: int | None, repeat: int, lanes: bool | None = None) -> SimulationResult:
    K = scenario.steps if steps is None else steps
    simulated = K * scenario.control_period
    print(f"scenario {scenario.name}: {K} steps, T = {scenario.control_period} s, "
          f"{simulated:.2f} simulated s, integrator {scenario.integrator.method} "
          f"(substeps {scenario.integrator.substeps}), python {sys.version.split()[0]}, "
          f"followers {'as NumPy lanes' if lanes else 'one at a time' if lanes is not None else 'default'}")
    walls: list[float] = []
    cpus: list[float] = []
    result: SimulationResult | None = None
    for r in range(repeat):
        wall, cpu, result = _timed(scenario, steps, lanes)
        walls.append(wall)
        cpus.append(cpu)
        print(f"  run {r + 1}: wall {wall:.3f} s, cpu {cpu:.3f} s, {K / wall:,.0f} steps/s, "
              f"real-time factor {simulated / wall:,.1f}")
    best = min(walls)
    print(f"best:   wall {best:.3f} s, {K / best:,.0f} steps/s, real-time factor {simulated / best:,.1f}")
    print(f"median: wall {statistics.median(walls):.3f} s, cpu {statistics.median(cpus):.3f} s "
          f"(min cpu {min(cpus):.3f} s)")
    assert result is not None
    return result


def compare_dop853(document: dict[str, Any], steps: int | None, substeps: int, rtol: float,
                   window_start: float = 50.0) -> None:
    rk4 = _unquantized(document, {"method": "rk4", "substeps": substeps})
    ref = _unquantized(document, {"method": "dop853", "rtol": rtol})
    K = rk4.steps if steps is None else steps
    print(f"\nRK4 (substeps {substeps}) vs DOP853 (rtol {rtol:g}, atol {rtol * 1e-2:g}), "
          f"identity quantizers, {K} steps:")
    wall_a, _, a = _timed(rk4, steps)
    print(f"  rk4 run:    {wall_a:.2f} s wall")
    wall_b, _, b = _timed(ref, steps)
    print(f"  dop853 run: {wall_b:.2f} s wall")
    t = a.t
    for name, cols in (("eta", slice(0, 3)), ("v", slice(3, 6))):
        # the K recorded samples t_0..t_(K-1), plus the state at t_K
        x = np.concatenate([a[name], a.final_state[None, :, cols]])
        y = np.concatenate([b[name], b.final_state[None, :, cols]])
        diff = np.abs(x - y)
        k, i, c = np.unravel_index(int(np.argmax(diff)), diff.shape)
        at = t[k] if k < len(t) else len(t) * rk4.control_period
        per_follower = ", ".join(f"{diff[:, j, :].max():.3e}" for j in range(diff.shape[1]))
        print(f"  max |{name}_rk4 - {name}_dop853| = {diff.max():.3e} "
              f"(follower {i + 1}, component {c}, t = {at:.2f} s); per follower: {per_follower}")
        late = np.concatenate([t, [len(t) * rk4.control_period]]) >= window_start
        if np.any(late):
            print(f"    over t >= {window_start:g} s: {diff[late].max():.3e}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, default=REPO / "scenarios" / "paper_example.yaml")
    parser.add_argument("--steps", type=int, default=None, help="control steps (default: the full horizon)")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs (default 3)")
    parser.add_argument("--compare-dop853", action="store_true",
                        help="also compare RK4 against DOP853 with quantization switched off")
    parser.add_argument("--figures", action="store_true",
                        help="print the figures of merit of the (last) timed run")
    parser.add_argument("--window-start", type=float, default=50.0,
                        help="start of the steady-state window of --figures and --compare-dop853 [s] "
                             "(default 50)")
    parser.add_argument("--lanes", choices=("auto", "on", "off"), default="auto",
                        help="step the followers as NumPy lanes (on), one at a time (off) or as simulate() "
                             "picks (auto, the default: lanes from LANES_MIN_FOLLOWERS followers on)")
    parser.add_argument("--substeps", type=int, default=1, help="RK4 substeps for --compare-dop853")
    parser.add_argument("--rtol", type=float, default=1e-10, help="DOP853 rtol for --compare-dop853")
    args = parser.parse_args(argv)
    document = _load_document(args.scenario)
    scenario = parse_scenario(document, source=str(args.scenario))
    if args.repeat > 0 or args.figures:
        lanes = {"auto": None, "on": True, "off": False}[args.lanes]
        result = bench(scenario, args.steps, max(1, args.repeat), lanes)
        if args.figures:
            figures(result, args.window_start)
    if args.compare_dop853:
        compare_dop853(document, args.steps, args.substeps, args.rtol, args.window_start)
    return 0


if __name__ == "__main__":
    sys.exit(main())

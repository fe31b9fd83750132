"""The loop delay a scenario's law tolerates: in-process, no ROS.

The free-running fleet is a sampled loop: a plant's sample is quantized, the
controller computes tau from it, and tau acts on the plant some time later.
On a machine that cannot give the loop's processes the CPU when they wake, that
time grows. This runs the scenario with the in-process kernels
(fleet_core: the quantizers, the three kernels of the law, the plants' RK4),
every follower's controller acting at step k on what its inputs were at step
k - L (its own and its in-neighbours' q, the leader's p0, p0_dot: a loop delay
of L periods, from ``--from`` seconds on), tau held over each period as the
plants do, and prints for each L whether the fleet tracked or where it diverged.

    python benchmarks/bench_delay_margin.py                          # the paper example, delays from t = 0
    python benchmarks/bench_delay_margin.py --from 2 --duration 10   # the same delays once the start is over

The figures are in docs/free_running.md ("Priority of the loop").
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

#: a three-vector (eta, vbar and their quantized values)
Vec3 = tuple[float, float, float]

ROOT = Path(__file__).resolve().parents[1]


def run(scenario_path: Path, delay: int, start: float, duration: float) -> str:
    """One run with a loop delay of ``delay`` periods from ``start`` s on: 'tracked ...' or 'diverged ...'."""
    from fleet_core.errors import DivergenceError, QuantizerError
    from fleet_core.integrators import integrate_period
    from fleet_core.quantizers import StateQuantizer
    from fleet_core.scenario import load_scenario
    from fleet_core.simulator import neighbour_alpha
    from fleet_core.vessel import State6, earth_velocity_kernel, require_finite_state

    sc = load_scenario(scenario_path)
    T, n, g = sc.control_period, sc.N, sc.graph
    laws = [sc.law(i) for i in range(n)]
    quants = [StateQuantizer(f.quantizer) for f in sc.followers]
    nbrs = [[k for k, _ in g.in_neighbours(i)] for i in range(n)]
    order, sweeps = g.topological_order(), g.jacobi_sweeps()
    states: list[State6] = [(*f.eta0, *f.v0) for f in sc.followers]
    thetahat = [f.thetahat0 for f in sc.followers]
    seen: list[tuple[list[tuple[Vec3, Vec3]], float]] = []  # (q of every follower, t) at each step
    worst = 0.0
    steps = round(duration / T)
    for k in range(steps):
        t = k * T
        try:
            q = [quants[i]((s[0], s[1], s[2]), earth_velocity_kernel(s[2], (s[3], s[4], s[5])))
                 for i, s in enumerate(states)]
        except QuantizerError:
            return f"diverged at t = {t:.2f} s (a state left the quantizer's range)"
        seen.append((q, t))
        held, t_held = seen[max(0, k - delay)] if t >= start else seen[k]
        p0, p0_dot = sc.leader.p0(t_held), sc.leader.p0_dot(t_held)
        errs = [laws[i].tracking_errors(held[i][0], held[i][1], [held[j] for j in nbrs[i]], p0, p0_dot)
                for i in range(n)]
        alphas = neighbour_alpha(laws, nbrs, order, sweeps, [e[0] for e in errs], [e[1] for e in errs])
        for i in range(n):
            out = laws[i].control(held[i][0], held[i][1], errs[i][0], alphas[i][0], alphas[i][1], thetahat[i])
            thetahat[i] = thetahat[i] + T * out.thetahat_dot
            states[i] = integrate_period(sc.followers[i].plant, states[i], out.tau, t, T, sc.integrator)
            try:
                require_finite_state(states[i], sc.followers[i].name, k, t)
            except DivergenceError:
                return f"diverged at t = {t:.2f} s ({sc.followers[i].name})"
            if abs(states[i][0]) > 1e3 or abs(states[i][1]) > 1e3:
                return f"diverged at t = {t:.2f} s ({sc.followers[i].name} more than 1 km away)"
            if t >= start + 1.0:
                p = sc.leader.p0(t + T)
                worst = max(worst, math.hypot(states[i][0] - p[0], states[i][1] - p[1]))
    return f"tracked: max |p_i - p0| {worst:.3f} m from {start + 1:g} s on"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper_example.yaml")
    ap.add_argument("--delays", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5, 6, 8, 10],
                    help="loop delays to try, in control periods (default 0..10)")
    ap.add_argument("--from", dest="start", type=float, default=0.0,
                    help="fleet time [s] from which the delay applies (default 0: the start)")
    ap.add_argument("--duration", type=float, default=6.0, help="seconds simulated per delay (default 6)")
    args = ap.parse_args(argv)
    if any(d < 0 for d in args.delays) or not args.duration > 0 or not 0 <= args.start < args.duration:
        ap.error("--delays must be >= 0, --duration > 0, --from in [0, duration)")
    if not args.scenario.is_file():
        ap.error(f"--scenario {args.scenario}: no such file")
    from fleet_core.scenario import load_scenario

    T = load_scenario(args.scenario).control_period
    print(f"{args.scenario.name}: loop delay from t = {args.start:g} s, {args.duration:g} s each")
    for d in args.delays:
        print(f"  {d:3d} periods ({d * T * 1e3:5.1f} ms): {run(args.scenario, d, args.start, args.duration)}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""In-process sampled-data simulator (INTERPRETATION section 6) on the paper example.

Reference figures, from one full run of the paper example (31,416 steps,
t in [0, 100 pi], RK4, hysteresis chi0 = 0.02, delta = 0.05;
``python3 benchmarks/bench_core.py --figures --repeat 1``):

* RMS |p_i - p0| over t in [50, 100 pi]: 0.0219, 0.0219, 0.0222 (followers 1-3);
  every 10 s window after t = 50 s has an RMS between 0.017 and 0.028; the
  window [50, 60] has 0.0209, 0.0246, 0.0215.
* max |p_i - p0| over [50, 100 pi]: 0.054, 0.049, 0.053; over [0, 60] it is the
  initial error (0.27, 0.67, 0.48).
* peak |tau| over [0, 60]: 483, 949, 238 (the initial transient); after 50 s
  below 128.
* the same scenario with identity quantizers has an RMS over [50, 60] of about
  0.0023: the 0.02 level above is the quantization's doing.

The thresholds below sit well outside those figures but far inside what a
broken controller, quantizer or integrator would give. They are not tight:
the hysteresis quantizer switches discontinuously, so an ulp-level difference
in sin/cos between platforms may change a switching instant and move the
trajectory by chi0-sized amounts.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal

from fleet_core.integrators import integrate_period
from fleet_core.metrics import quantizer_changes, run_metrics, tracking_error
from fleet_core.quantizers import StateQuantizer
from fleet_core.scenario import load_scenario, parse_scenario
from fleet_core.simulator import (
    LEADER_SERIES,
    SCALAR_SERIES,
    VECTOR_SERIES,
    SimulationResult,
    neighbour_alpha,
    simulate,
)
from fleet_core.vessel import rotation

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper_example.yaml"
STEPS = 6001          # t_0 .. t_6000 = 60 s

#: RMS |p_i - p0| over t in [50, 60] must stay below this (full-run steady
#: state 0.022, worst 10 s window 0.028) and above this (identity quantizers
#: give 0.0023).
RMS_MAX = 0.04
RMS_MIN = 0.01


@pytest.fixture(scope="module")
def paper_run():
    return simulate(load_scenario(PAPER), steps=STEPS)


def _doc():
    with open(PAPER, encoding="utf-8") as fh:
        return yaml.safe_load(fh)


def test_series_shapes(paper_run):
    r = paper_run
    assert_allclose(r.t, np.arange(STEPS) * 0.01, rtol=0, atol=0)
    for name in VECTOR_SERIES:
        assert r[name].shape == (STEPS, 3, 3) and r[name].dtype == np.float64
    for name in SCALAR_SERIES:
        assert r[name].shape == (STEPS, 3)
    for name in LEADER_SERIES:
        assert r[name].shape == (STEPS, 3)
    assert r.final_state.shape == (3, 6)
    assert len(r.quantizer_memory) == 3 and all(len(m) == 6 for m in r.quantizer_memory)


def test_paper_example_60s_bounded_and_tracking(paper_run):
    r = paper_run
    for name, values in r.series.items():
        assert np.all(np.isfinite(values)), name
    err = tracking_error(r["eta"], r["p0"])
    assert_allclose(err[0], [0.2648, 0.6687, 0.4836], atol=1e-4)       # initial errors
    assert err.max() <= 1.0
    assert np.abs(r["v"]).max() < 5.0
    assert np.abs(r["tau"]).max() < 2000.0
    assert np.abs(r["tau"][r.t >= 50]).max() < 300.0
    assert np.all((r["thetahat"] > -2.5) & (r["thetahat"] < 1.0))
    window = (r.t >= 50) & (r.t <= 60)
    rms = np.sqrt(np.mean(err[window] ** 2, axis=0))
    assert np.all(rms < RMS_MAX), rms
    assert np.all(rms > RMS_MIN), rms
    assert err[window].max() < 0.1
    # the same through the metrics module
    ms = run_metrics([f.name for f in r.scenario.followers], r.t, r["eta"], r["p0"], r["thetahat"],
                     r["tau"], r["q_eta"], r["q_vbar"], 0.01, window_start=50.0)
    assert_allclose([m.rms_tracking_error for m in ms], np.sqrt(np.mean(err[r.t >= 50] ** 2, axis=0)))
    changes = quantizer_changes(r["q_vbar"])
    assert changes.shape == (3, 3) and np.all(changes > 100)


def test_recorded_series_are_consistent(paper_run):
    """Each row is what the kernels give from the row's own inputs."""
    r = paper_run
    sc = r.scenario
    laws = [sc.law(i) for i in range(sc.N)]
    neighbours = [[k for k, _ in sc.graph.in_neighbours(i)] for i in range(sc.N)]
    order = sc.graph.topological_order()
    plants = [f.plant for f in sc.followers]
    T = sc.control_period
    # thetahat_(k+1) = thetahat_k + T thetahat_dot_k, exactly
    assert_array_equal(r["thetahat"][1:], r["thetahat"][:-1] + T * r["thetahat_dot"][:-1])
    assert_array_equal(r["thetahat"][0], [-1.9, 0.6, -0.8])
    assert_array_equal(r["eta"][0], [f.eta0 for f in sc.followers])
    assert_array_equal(r["e2"], r["q_vbar"] - r["alpha"])
    for k in (0, 1, 777, 3000, STEPS - 1):
        t = k * T
        assert r["p0"][k].tolist() == list(sc.leader.p0(t))
        assert r["p0_dot"][k].tolist() == list(sc.leader.p0_dot(t))
        q = [(tuple(r["q_eta"][k, i]), tuple(r["q_vbar"][k, i])) for i in range(sc.N)]
        errs = [laws[i].tracking_errors(q[i][0], q[i][1], [q[j] for j in neighbours[i]],
                                        tuple(r["p0"][k]), tuple(r["p0_dot"][k])) for i in range(sc.N)]
        alphas = neighbour_alpha(laws, neighbours, order, 0, [e[0] for e in errs], [e[1] for e in errs])
        for i in range(sc.N):
            assert_allclose(r["vbar"][k, i], rotation(r["eta"][k, i, 2]) @ r["v"][k, i], rtol=1e-14, atol=1e-15)
            assert r["e1"][k, i].tolist() == list(errs[i][0])
            assert r["alpha"][k, i].tolist() == list(alphas[i][0])
            assert r["alpha_dot"][k, i].tolist() == list(alphas[i][1])
            out = laws[i].control(q[i][0], q[i][1], errs[i][0], alphas[i][0], alphas[i][1],
                                  float(r["thetahat"][k, i]))
            assert r["tau"][k, i].tolist() == list(out.tau)
            assert r["thetahat_dot"][k, i] == out.thetahat_dot
            # the plant integrates [t_k, t_(k+1)] from the recorded state with tau_k held
            state = tuple(r["eta"][k, i]) + tuple(r["v"][k, i])
            nxt = integrate_period(plants[i], state, out.tau, t, T, sc.integrator)
            expect = r.final_state[i] if k == STEPS - 1 else np.concatenate([r["eta"][k + 1, i], r["v"][k + 1, i]])
            assert list(nxt) == expect.tolist()


def test_quantized_series_replay(paper_run):
    """q(eta), q(vbar) are the hysteresis quantizer fed eta(t_k), vbar(t_k) in order."""
    r = paper_run
    for i, f in enumerate(r.scenario.followers):
        sq = StateQuantizer(f.quantizer)
        got = [sq(tuple(e), tuple(v)) for e, v in zip(r["eta"][:, i], r["vbar"][:, i])]
        assert_array_equal(np.array([g[0] for g in got]), r["q_eta"][:, i])
        assert_array_equal(np.array([g[1] for g in got]), r["q_vbar"][:, i])
        assert sq.memory() == r.quantizer_memory[i]
        assert all(sq.parts[0].in_output_set(x) for x in np.unique(r["q_eta"][:, i]))


def test_deterministic(paper_scenario):
    a = simulate(paper_scenario, steps=300)
    b = simulate(load_scenario(PAPER), steps=300)
    for name in a.series:
        assert_array_equal(a[name], b[name])
    assert_array_equal(a.final_state, b.final_state)
    assert a.quantizer_memory == b.quantizer_memory


def test_progress_callback(paper_scenario):
    calls = []
    simulate(paper_scenario, steps=250, progress=lambda k, K: calls.append((k, K)))
    assert calls[0] == (1, 250) and calls[-1] == (250, 250)
    assert [c[0] for c in calls] == sorted(c[0] for c in calls)


def test_save_load_round_trip(paper_scenario, tmp_path):
    r = simulate(paper_scenario, steps=50)
    path = r.save(tmp_path / "run.npz")
    assert path.exists()
    back = SimulationResult.load(path)
    assert back.scenario.name == "paper_example" and back.scenario.steps == 31416
    assert back.scenario.followers == paper_scenario.followers
    assert_array_equal(back.t, r.t)
    assert_array_equal(back.final_state, r.final_state)
    assert back.quantizer_memory == r.quantizer_memory
    assert set(back.series) == set(r.series)
    for name in r.series:
        assert back[name].dtype == np.float64
        assert_array_equal(back[name], r[name])
    # NumPy appends .npz to a bare name; save() returns the path it wrote
    bare = r.save(tmp_path / "bare")
    assert bare == tmp_path / "bare.npz" and bare.exists()
    assert_array_equal(SimulationResult.load(bare)["tau"], r["tau"])


def _unquantized(steps, integrator):
    doc = _doc()
    doc["quantizer"] = {"kind": "identity"}
    doc["integrator"] = integrator
    doc["duration"] = steps * 0.01
    return parse_scenario(doc)


def test_rk4_agrees_with_dop853_identity_quantizers():
    """Over the first 2 s (the stiffest part: the initial transient), RK4 with
    one step per period stays within 1.3e-8 (eta) and 1.6e-7 (v) of DOP853 at
    rtol 1e-10; four substeps cut that by about 4^4."""
    steps = 200
    ref = simulate(_unquantized(steps, {"method": "dop853", "rtol": 1e-10}))
    rk1 = simulate(_unquantized(steps, {"method": "rk4", "substeps": 1}))
    rk4 = simulate(_unquantized(steps, {"method": "rk4", "substeps": 4}))
    assert ref.scenario.integrator.method == "dop853"
    d_eta = np.abs(rk1["eta"] - ref["eta"]).max()
    d_v = np.abs(rk1["v"] - ref["v"]).max()
    assert 0.0 < d_eta < 1e-7
    assert 0.0 < d_v < 1e-6
    assert np.abs(rk1.final_state - ref.final_state).max() < 1e-7
    assert np.abs(rk4["eta"] - ref["eta"]).max() < d_eta / 100
    assert np.abs(rk4["v"] - ref["v"]).max() < d_v / 100
    # with identity quantizers the recorded quantized values are the states
    assert_array_equal(rk1["q_eta"], rk1["eta"])
    assert_array_equal(rk1["q_vbar"], rk1["vbar"])


def test_cyclic_graph_runs_and_tracks():
    """The Jacobi path of the simulator (a follower cycle) on the paper vessels."""
    doc = _doc()
    doc["graph"] = {"adjacency": [[0, 0, 1], [1, 0, 0], [0, 1, 0]], "leader_weights": [1, 0, 0]}
    doc["duration"] = 5.0
    sc = parse_scenario(doc)
    assert sc.graph.topological_order() is None
    assert sc.graph.jacobi_sweeps() == 150      # loop gain 1/2 per cycle: (1/2)^50 < 1e-15
    r = simulate(sc)
    assert np.all(np.isfinite(r["eta"]))
    err = tracking_error(r["eta"], r["p0"])
    assert err[0].max() > 0.6
    assert err[100:].max() < 0.1
    # alpha solves (H kron I3) alpha = -Cbar1 e1 at every recorded step
    laws = [sc.law(i) for i in range(3)]
    cb = np.array([law.cbar1 for law in laws])
    for k in (0, 250, 499):
        assert_allclose(sc.graph.H @ r["alpha"][k], -cb * r["e1"][k], atol=1e-10)


def test_with_duration_and_steps(paper_scenario):
    short = paper_scenario.with_duration(0.05)
    r = simulate(short)
    assert r.t.shape == (5,) and r["eta"].shape == (5, 3, 3)
    assert math.isclose(r.t[-1], 0.04)
    r2 = simulate(copy.deepcopy(short), steps=3)
    assert_array_equal(r2["tau"], r["tau"][:3])


def test_paper_example_full_leader_period_bounded_and_tracking(paper_scenario):
    """Issue figures: one leader period (100 pi s, 31,416 steps) stays bounded and tracks."""
    r = simulate(paper_scenario)
    assert len(r.t) == 31416
    for name, values in r.series.items():
        assert np.all(np.isfinite(values)), name
    err = tracking_error(r["eta"], r["p0"])
    after = r.t >= 50
    rms = np.sqrt(np.mean(err[after] ** 2, axis=0))
    # measured 0.02195, 0.02187, 0.02224 (README): small, and clearly above the
    # unquantized 0.002, so quantization is doing something
    assert np.all(rms < RMS_MAX) and np.all(rms > RMS_MIN), rms
    assert err[after].max() < 0.1
    assert np.abs(r["tau"][after]).max() < 300.0
    assert np.abs(r["v"]).max() < 5.0
    # the printed adaptive law's leakage drives thetahat to about 0 (README "Figures")
    assert np.all(np.abs(r["thetahat"][-1]) < 0.01)


def test_a_diverging_loop_raises_divergence_error_naming_the_follower():
    """The printed law on a circle (headings far from 0) diverges; the simulator says where."""
    from fleet_core.errors import DivergenceError
    from fleet_core.scenario import parse_scenario

    doc = yaml.safe_load((PAPER.parent / "five_vessels_circle.yaml").read_text(encoding="utf-8"))
    assert doc["controller"]["variant"] == "frame_consistent"
    doc["controller"]["variant"] = "paper"
    with pytest.raises(DivergenceError, match=r"^vessel_\d: .*step \d+ \(t = [\d.]+ s\)"):
        simulate(parse_scenario(doc))


def test_five_vessel_template_tracks_with_the_frame_consistent_law():
    r = simulate(load_scenario(PAPER.parent / "five_vessels_circle.yaml"))
    err = tracking_error(r["eta"], r["p0"])
    rms = np.sqrt(np.mean(err[r.t >= 50] ** 2, axis=0))
    assert rms.shape == (5,) and np.all(rms < 0.1), rms


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _same_bits(a, b):
    assert set(a.series) == set(b.series)
    for name in a.series:
        assert_array_equal(_bits(a[name]), _bits(b[name]), err_msg=name)
    assert_array_equal(_bits(a.final_state), _bits(b.final_state))
    assert a.quantizer_memory == b.quantizer_memory


@pytest.mark.parametrize("name, steps, edit", [
    ("paper_example.yaml", 2000, None),
    ("paper_example.yaml", 300, "substeps"),
    ("paper_example.yaml", 300, "own_disturbance"),
    ("paper_example.yaml", 300, "plant_model"),
    ("paper_example.yaml", 300, "thrusters"),
    ("paper_example_logarithmic.yaml", 500, None),
    ("paper_example_uniform.yaml", 500, None),
    ("paper_example_unquantized.yaml", 300, None),
    ("cyclic_example.yaml", 300, None),
    ("five_vessels_circle.yaml", 1500, None),
    ("fleet_10_tree.yaml", 1000, None),
    ("fleet_30_knearest.yaml", 150, None),
])
def test_fleet_lanes_give_the_bits_of_one_follower_at_a_time(name, steps, edit):
    """Every follower a NumPy lane (fleet_core.lanes) and one follower at a time: every series bitwise equal."""
    doc = yaml.safe_load((PAPER.parent / name).read_text(encoding="utf-8"))
    if edit == "substeps":
        doc["integrator"] = {"method": "rk4", "substeps": 3}
    if edit == "own_disturbance":  # one follower with a disturbance of its own: xi(t) as lanes too
        doc["followers"][1]["disturbance"] = {"kind": "sinusoid", "components": [
            [{"amplitude": 0.3, "frequency": 0.07, "phase": 0.1, "function": "cos"}], [], []]}
    if edit == "plant_model":  # model error: the plants' own M and damping, lanes of their values
        doc["followers"][2]["plant_model"] = {"M": {"scale": 1.3}, "damping": {"scale": 0.7}}
    if edit == "thrusters":  # thrusters are stepped one follower at a time: lanes=True falls back to that
        doc["followers"][0]["thrusters"] = {"saturation": 40, "lag": 0.05}
    sc = parse_scenario(doc)
    one = simulate(sc, steps=steps, lanes=False)
    many = simulate(sc, steps=steps, lanes=True)
    _same_bits(one, many)
    assert np.abs(one["v"]).max() > 0.1  # the run moved


def test_fleet_lanes_diverge_where_one_follower_at_a_time_does():
    from fleet_core.errors import DivergenceError

    doc = yaml.safe_load((PAPER.parent / "five_vessels_circle.yaml").read_text(encoding="utf-8"))
    doc["controller"]["variant"] = "paper"
    sc = parse_scenario(doc)
    messages = []
    for lanes in (False, True):
        with pytest.raises(DivergenceError) as info:
            simulate(sc, lanes=lanes)
        messages.append(str(info.value))
    assert messages[0] == messages[1]


def test_series_streamed_in_blocks(paper_scenario):
    """on_block hands over every recorded row once, in order; keep=False keeps none of them."""
    from fleet_core.metrics import MetricsAccumulator
    from fleet_core.simulator import BLOCK_ROWS, METRICS_SERIES

    steps = 2 * BLOCK_ROWS + 17
    full = simulate(paper_scenario, steps=steps, record="metrics")
    blocks = []
    acc = MetricsAccumulator(3, 0.01, window_start=5.0)
    names = [f.name for f in paper_scenario.followers]

    def take(k0, block):
        blocks.append((k0, {k: v.copy() for k, v in block.items()}))
        acc.add(block["t"], block["eta"], block["p0"], block["thetahat"], block["tau"], block["q_eta"],
                block["q_vbar"])

    streamed = simulate(paper_scenario, steps=steps, record="metrics", keep=False, on_block=take)
    assert streamed.series == {}
    assert [k0 for k0, _ in blocks] == [0, BLOCK_ROWS, 2 * BLOCK_ROWS]
    assert set(blocks[0][1]) == set(METRICS_SERIES) | {"t"}
    for name in METRICS_SERIES:
        assert_array_equal(_bits(np.concatenate([b[name] for _, b in blocks])), _bits(full[name]))
    assert_array_equal(np.concatenate([b["t"] for _, b in blocks]), full.t)
    assert_array_equal(streamed.final_state, full.final_state)
    # the figures from blocks: counts, maxima and final values exact, the RMS to rounding
    ref = run_metrics(names, full.t, full["eta"], full["p0"], full["thetahat"], full["tau"], full["q_eta"],
                      full["q_vbar"], 0.01, window_start=5.0)
    got = acc.result(names)
    for r, g in zip(ref, got):
        assert (g.max_tracking_error, g.final_thetahat, g.peak_abs_tau, g.q_eta_changes, g.q_vbar_changes) \
            == (r.max_tracking_error, r.final_thetahat, r.peak_abs_tau, r.q_eta_changes, r.q_vbar_changes)
        assert sum(r.q_vbar_changes) > 10
        assert math.isclose(g.rms_tracking_error, r.rms_tracking_error, rel_tol=1e-13)


def test_simulate_many_gives_each_scenario_its_own_bits():
    """Several study points side by side as lanes: each result is simulate() of its scenario alone."""
    from fleet_core.simulator import lanes_compatible, simulate_many

    docs = []
    for j, (delta, c1, psi, leader_phase) in enumerate(
            [(0.05, 1.0, 0.4, None), (0.2, 2.0, 0.0, None), (0.01, 0.5, 1.2, 0.3), (0.1, 1.0, 2.0, None)]):
        doc = _doc()
        doc["quantizer"]["delta"] = delta
        for f in doc["followers"]:
            f["gains"]["C1"] = [c * c1 for c in f["gains"]["C1"]]
        doc["followers"][0]["initial"]["eta"][2] = psi
        if leader_phase is not None:  # one point with a leader of its own
            doc["leader"]["components"][0][0]["phase"] = leader_phase
        if j == 3:  # and one with another graph
            doc["graph"] = {"adjacency": [[0, 0, 0], [1, 0, 0], [1, 1, 0]], "leader_weights": [1, 0, 0]}
        docs.append(doc)
    scenarios = [parse_scenario(d) for d in docs]
    assert lanes_compatible(scenarios, 1500)
    many = simulate_many(scenarios, steps=1500, record="all")
    for sc, got in zip(scenarios, many):
        _same_bits(simulate(sc, steps=1500, lanes=False), got)
    cyclic = parse_scenario(yaml.safe_load((PAPER.parent / "cyclic_example.yaml").read_text(encoding="utf-8")))
    assert not lanes_compatible([scenarios[0], cyclic])
    with pytest.raises(ValueError, match="not of one shape"):
        simulate_many([scenarios[0], cyclic])

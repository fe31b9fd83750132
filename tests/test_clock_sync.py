"""fleet_core.clock_sync: NTP's four timestamps, the min-RTT filter, the drift fit (pure, no ROS)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from fleet_core.clock_sync import (ClockEstimate, ClockOffsetEstimator, ClockShift, ClockSyncError,
                                   ClockSyncSettings, estimate, offset_delay)

MS = 1_000_000


def exchanges(rng: np.random.Generator, *, offset_ns: float, drift_ppm: float, n: int, period_ns: int,
              base_ns: int = 200_000, queue_ns: float = 0.0, loss: float = 0.0, t0: int = 10**18):
    """Synthetic exchanges of a host whose clock reads shore + offset + drift * (shore - t0).

    Each direction takes base_ns plus an exponential queueing delay of mean queue_ns (independent, so
    asymmetric); a lost request or answer drops the exchange.
    """
    def host(shore: float) -> int:
        return round(shore + offset_ns + drift_ppm * 1e-6 * (shore - t0))

    out = []
    for k in range(n):
        s1 = t0 + k * period_ns + rng.uniform(0, 1000)
        up = base_ns + (rng.exponential(queue_ns) if queue_ns else 0.0)
        down = base_ns + (rng.exponential(queue_ns) if queue_ns else 0.0)
        if rng.random() < loss or rng.random() < loss:
            continue
        s2 = s1 + up
        s3 = s2 + 30_000  # the responder's own time
        s4 = s3 + down
        out.append((host(s1), round(s2), round(s3), host(s4), s4))
    return out


def true_offset(shore_ns: float, offset_ns: float, drift_ppm: float, t0: int = 10**18) -> float:
    return offset_ns + drift_ppm * 1e-6 * (shore_ns - t0)


def test_offset_delay_of_a_symmetric_exchange_is_exact():
    # host 5 ms ahead; 1 ms each way; the shore holds the request 0.2 ms
    t1 = 1_000 * MS
    t2 = t1 - 5 * MS + 1 * MS
    t3 = t2 + MS // 5
    t4 = t3 + 5 * MS + 1 * MS
    offset, delay = offset_delay(t1, t2, t3, t4)
    assert offset == 5 * MS
    assert delay == 2 * MS


def test_asymmetry_error_is_within_half_the_round_trip():
    t1 = 0
    t2 = 3 * MS            # 3 ms up (offset 0)
    t3 = t2
    t4 = t3 + 1 * MS       # 1 ms down
    offset, delay = offset_delay(t1, t2, t3, t4)
    assert abs(offset - 0.0) <= delay / 2
    assert offset == -1 * MS


def test_out_of_order_timestamps_are_refused():
    with pytest.raises(ClockSyncError, match="out of order"):
        offset_delay(10, 0, 5, 9)
    with pytest.raises(ClockSyncError, match="out of order"):
        offset_delay(0, 10, 5, 20)


def test_constant_offset_on_a_quiet_link_to_a_microsecond():
    rng = np.random.default_rng(1)
    est = ClockOffsetEstimator()
    for t1, t2, t3, t4, _ in exchanges(rng, offset_ns=-50 * MS, drift_ppm=0.0, n=20, period_ns=100 * MS):
        e = est.add(t1, t2, t3, t4)
    assert isinstance(e, ClockEstimate)
    assert abs(e.offset_ns - (-50 * MS)) < 1_000
    assert e.drift_ppm == 0.0  # 2 s of samples: too short a span for a fit
    assert e.uncertainty_ns == pytest.approx(200_000, abs=2_000)
    assert e.samples == 20


def test_min_rtt_filter_beats_the_mean_on_a_queueing_lossy_link():
    """5 % loss each way, 5 ms mean queueing each way (asymmetric per sample): the mean is off, the filter not."""
    rng = np.random.default_rng(7)
    ex = exchanges(rng, offset_ns=80 * MS, drift_ppm=0.0, n=60, period_ns=500 * MS, queue_ns=5 * MS, loss=0.05)
    assert len(ex) < 60  # some were lost
    est = ClockOffsetEstimator()
    for t1, t2, t3, t4, _ in ex:
        e = est.add(t1, t2, t3, t4)
    assert e is not None
    assert abs(e.offset_ns - 80 * MS) < 1 * MS
    assert abs(e.offset_ns - 80 * MS) <= e.uncertainty_ns
    raw = np.array([offset_delay(*x[:4])[0] for x in ex])
    assert abs(raw.mean() - 80 * MS) > abs(e.offset_ns - 80 * MS)


def test_drift_is_the_slope_and_is_extrapolated():
    rng = np.random.default_rng(3)
    ex = exchanges(rng, offset_ns=-50 * MS, drift_ppm=100.0, n=40, period_ns=1000 * MS)
    est = ClockOffsetEstimator()
    for t1, t2, t3, t4, _ in ex:
        e = est.add(t1, t2, t3, t4)
    assert e is not None
    assert e.drift_ppm == pytest.approx(100.0, abs=1.0)
    # 10 s after the last exchange the drift has moved the offset by 1 ms; the estimate follows it
    shore_later = ex[-1][4] + 10_000 * MS
    host_later = round(shore_later + true_offset(shore_later, -50 * MS, 100.0))
    assert abs(e.offset_at(host_later) - true_offset(shore_later, -50 * MS, 100.0)) < 20_000
    assert abs(e.to_shore(host_later) - shore_later) < 20_000


def test_window_forgets_old_samples():
    rng = np.random.default_rng(5)
    settings = ClockSyncSettings(window_ns=10_000 * MS)
    est = ClockOffsetEstimator(settings)
    for t1, t2, t3, t4, _ in exchanges(rng, offset_ns=0.0, drift_ppm=0.0, n=30, period_ns=1000 * MS):
        est.add(t1, t2, t3, t4)
    # the clock was stepped by 7 ms (chrony corrected it): after a window the old samples are gone
    for t1, t2, t3, t4, _ in exchanges(rng, offset_ns=7 * MS, drift_ppm=0.0, n=15, period_ns=1000 * MS,
                                       t0=10**18 + 31_000 * MS):
        e = est.add(t1, t2, t3, t4)
    assert e is not None and abs(e.offset_ns - 7 * MS) < 50_000


def test_capacity_is_a_ring():
    rng = np.random.default_rng(9)
    est = ClockOffsetEstimator(capacity=8)
    for t1, t2, t3, t4, _ in exchanges(rng, offset_ns=1 * MS, drift_ppm=0.0, n=20, period_ns=100 * MS):
        est.add(t1, t2, t3, t4)
    assert est.count == 8
    assert est.current is not None and est.current.samples == 8


def test_estimate_validates_shapes_and_empty():
    assert estimate(np.zeros(0), np.zeros(0), np.zeros(0)) is None
    with pytest.raises(ClockSyncError, match="shapes"):
        estimate(np.zeros(3), np.zeros(2), np.zeros(3))


def test_settings_are_validated():
    with pytest.raises(ClockSyncError, match="bin_ns"):
        ClockSyncSettings(bin_ns=0)
    with pytest.raises(ClockSyncError, match="min_fit_bins"):
        ClockSyncSettings(min_fit_bins=1)


def test_clock_shift_round_trip_and_effect():
    shift = ClockShift(offset_ns=-50 * MS, drift_ppm=100.0, t_ref=10**18)
    assert ClockShift.decode(shift.encode()) == shift
    assert shift.apply(10**18) == 10**18 - 50 * MS
    assert shift.apply(10**18 + 10 * 10**9) == 10**18 + 10 * 10**9 - 50 * MS + 1 * MS
    with pytest.raises(ClockSyncError, match="expected offset_ns"):
        ClockShift.decode("1,2")
    with pytest.raises(ClockSyncError, match="expected offset_ns"):
        ClockShift.decode("a,b,c")


# --- the time source of a process (fleet_ros.time_source: pure, reads the environment once) ---------------------


def test_host_clock_without_hosts_is_the_system_clock():
    import time

    from fleet_ros.time_source import HostClock

    clock = HostClock.from_env({})
    before = time.time_ns()
    now = clock.shore_ns()
    assert before <= now <= time.time_ns()
    assert clock.to_shore(123) == 123


def test_host_clock_shift_and_correction():
    from fleet_core.clock_sync import ClockEstimate
    from fleet_ros.time_source import (CORRECTION_ENV, DRIFT_ENV, HOST_ENV, OFFSET_ENV, SYNC_ROLE_ENV, T_REF_ENV,
                                       HostClock)

    env = {HOST_ENV: "vessel_1", SYNC_ROLE_ENV: "client", OFFSET_ENV: "-50", T_REF_ENV: "0"}
    clock = HostClock.from_env(env)
    assert (clock.host, clock.role, clock.correct) == ("vessel_1", "client", True)
    assert clock.shift == ClockShift(offset_ns=-50 * MS, drift_ppm=0.0, t_ref=0)
    drifting = HostClock.from_env({DRIFT_ENV: "100", T_REF_ENV: "1000"})
    assert drifting.shift == ClockShift(0, 100.0, 1000)
    with pytest.raises(ValueError, match="expected numbers"):
        HostClock.from_env({OFFSET_ENV: "fifty"})
    import time

    def read_between(read: Callable[[], int], shift_ns: int) -> None:
        """``read()`` is the true time plus ``shift_ns``: between two readings of the true time taken around it,
        exactly (no tolerance: a preempted reading only widens the bracket)."""
        before = time.time_ns()
        got = read()
        after = time.time_ns()
        assert before + shift_ns <= got <= after + shift_ns, (before, got, after, shift_ns)

    read_between(clock.system_ns, -50 * MS)
    clock.estimate = ClockEstimate(-50 * MS, 100_000, 0.0, 0, 8, 200_000)
    read_between(clock.shore_ns, 0)  # corrected back onto the shore's clock
    off = HostClock.from_env({**env, CORRECTION_ENV: "off"})
    off.estimate = clock.estimate
    read_between(off.shore_ns, -50 * MS)  # measured, not applied
    with pytest.raises(ValueError, match="expected on or off"):
        HostClock.from_env({CORRECTION_ENV: "maybe"})
    with pytest.raises(ValueError, match="FLEET_TIME_SYNC"):
        HostClock.from_env({SYNC_ROLE_ENV: "boss"})


def test_estimate_values_round_trip():
    from fleet_core.clock_sync import ESTIMATE_KEYS, estimate_of_values, estimate_values

    est = ClockEstimate(-50_012_345.0, 210_000.0, 99.875, 10**18, 17, 420_000)
    values = estimate_values(est, corrected=True, exchanges=20, answers=17, bytes_out=2000, bytes_in=2100)
    assert set(values) == set(ESTIMATE_KEYS)
    assert estimate_of_values(values) == est
    with pytest.raises(ClockSyncError, match="no value 'drift_ppm'"):
        estimate_of_values({k: v for k, v in values.items() if k != "drift_ppm"})


# --- the clocks in the check (fleet_analysis.clocks) --------------------------------------------------------------


def _record(host: str, offsets_ms, *, corrected: bool = True, uncertainty_ms: float = 0.2, injected=None):
    from fleet_analysis.clocks import HostClockRecord

    n = len(offsets_ms)
    stamps = np.linspace(0.0, 10.0, n)
    return HostClockRecord(host, stamps, np.asarray(offsets_ms, dtype=float), np.full(n, uncertainty_ms),
                           np.zeros(n), corrected, {"exchanges": "9", "answers": "8"},
                           (10**18 + stamps * 1e9).astype(np.int64), injected)


def test_clock_check_passes_corrected_hosts_and_reports_each():
    from fleet_analysis.clocks import clock_invariant, clocks_dict

    records = [_record("vessel_1", [-50.1, -50.05, -50.0], injected=ClockShift(-50 * MS, 0.0, 10**18)),
               _record("leader", [0.1, 0.05, 0.02])]
    result = clock_invariant(records, 2.5, {"p0": np.array([1_000_000, 2_000_000])})
    assert result is not None and result.passed, result
    d = clocks_dict(records)
    assert d["vessel_1"]["offset_ms"] == -50.0 and d["vessel_1"]["uncertainty_ms"] == 0.2
    assert d["vessel_1"]["injected_offset_ms"] == -50.0
    assert d["vessel_1"]["error_ms_max_running"] == pytest.approx(0.05)  # the estimates at t > 0
    assert "injected_offset_ms" not in d["leader"]  # a real machine's truth is unknown
    assert d["leader"]["answers"] == 8


def test_clock_check_fails_an_uncorrected_offset_and_negative_ages():
    from fleet_analysis.clocks import clock_invariant

    records = [_record("vessel_1", [-50.0, -50.0], corrected=False), _record("vessel_3", [0.1, 0.1], corrected=False)]
    result = clock_invariant(records, 2.5, {"p0": np.array([-49_000_000, 1_000_000])})
    assert result is not None and not result.passed
    text = "\n".join(result.violations)
    assert "host vessel_1: its clock is -50.000 ms off the shore's and the run did not correct it" in text
    assert "vessel_3" not in text  # within the bound: no harm done
    assert "1 p0 inputs used more than 2.5 ms before their stamp (age down to -49.000 ms)" in text
    # within the bound a negative age is what a corrected clock leaves: not a violation
    within = clock_invariant([_record("leader", [0.1])], 2.5, {"p0": np.array([-200_000, 1_000_000])})
    assert within is not None and within.passed


def test_clock_check_fails_an_estimate_beyond_the_bound_and_is_absent_without_clocks():
    from fleet_analysis.clocks import clock_invariant

    result = clock_invariant([_record("vessel_2", [3.0], uncertainty_ms=4.0)], 2.5, {})
    assert result is not None and not result.passed
    assert "known only to +-4.000 ms" in result.violations[0]
    assert clock_invariant([], 2.5, {"p0": np.array([5, 6])}) is None  # one machine: nothing to check


def test_clock_options_need_free_mode_and_hosts():
    from fleet_bringup.bringup import check_options
    from fleet_bringup.run_cli import options_of, parse_args

    def problems(*argv: str) -> list[str]:
        return check_options(options_of(parse_args(["scenarios/paper_example.yaml", *argv])))

    assert any("--no-clock-correction: only with --mode free and --hosts" in p
               for p in problems("--no-clock-correction"))
    assert any("only with --mode free and --hosts" in p for p in problems("--mode", "free", "--clock-bound", "5"))
    assert any("--clock-bound: must lie in [0, 60000] ms" in p
               for p in problems("--mode", "free", "--hosts", "per-vessel", "--clock-bound", "-1"))
    assert not [p for p in problems("--mode", "free", "--hosts", "per-vessel", "--clock-bound", "5",
                                    "--no-clock-correction") if "clock" in p]


def test_max_margin_line_ignores_queued_samples():
    from fleet_core.clock_sync import max_margin_line

    # truth: 2 + 0.5 x; shortest trips 1 each way; three samples held in a queue, one way, by 40
    x = np.arange(10, dtype=float)
    truth = 2.0 + 0.5 * x
    lo, hi = truth - 1.0, truth + 1.0
    lo[[2, 5, 7]] -= 40.0  # a long trip widens that sample's interval: it no longer binds
    fitted = max_margin_line(x, lo, hi)
    assert fitted is not None
    assert fitted[0] == pytest.approx(2.0, abs=1e-9) and fitted[1] == pytest.approx(0.5, abs=1e-9)


def test_drift_on_a_lossy_queueing_link_against_the_schedule_of_the_client():
    """The client's schedule (fleet_ros.time_sync: a burst at 4 Hz, then trains of 3 every 8 s), 5 % loss each way,
    1 ms mean queueing each way: the correction applied between exchanges stays within 1 ms (p95 over seeds)."""
    errors = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        t0, drift = 10**18, 100.0
        times = [t0 + k * 250 * MS for k in range(24)]
        times += [times[-1] + (1000 + k * 8000 + j * 100) * MS for k in range(7) for j in range(3)]
        est = ClockOffsetEstimator()
        worst = 0.0
        for s1 in times:
            truth = 80 * MS + drift * 1e-6 * (s1 - t0)
            if est.current is not None and s1 > times[23]:
                worst = max(worst, abs(est.current.offset_at(round(s1 + truth)) - truth))
            if rng.random() < 0.05 or rng.random() < 0.05:
                continue
            s2 = s1 + 200_000 + rng.exponential(1 * MS)
            s3 = s2 + 30_000
            s4 = s3 + 200_000 + rng.exponential(1 * MS)
            est.add(round(s1 + truth), round(s2), round(s3), round(s4 + 80 * MS + drift * 1e-6 * (s4 - t0)))
        errors.append(worst)
        assert est.current is not None and abs(est.current.drift_ppm - drift) < 25.0
    assert np.percentile(errors, 95) < 1.0 * MS, np.percentile(errors, 95)


def test_clock_setup_round_trips_through_the_run_directory(tmp_path):
    from fleet_bringup.clock_setup import CLOCK_FILE, ClockSetup, load_clock_setup
    from fleet_ros.time_source import DRIFT_ENV, OFFSET_ENV, SYNC_ROLE_ENV, T_REF_ENV

    setup = ClockSetup("shore", ("vessel_1", "vessel_2"), {"vessel_1": "vessel_1", "vessel_2": "vessel_2.vessel_sim"},
                       {"vessel_2": ClockShift(80 * MS, 100.0, 10**18)}, False, 0.02, 10**18, emulated=False)
    import yaml

    (tmp_path / CLOCK_FILE).write_text(yaml.safe_dump(setup.to_document()))
    assert load_clock_setup(tmp_path) == setup
    assert load_clock_setup(tmp_path / "none") is None

    class Child:  # the part of fleet_bringup.processes.Child env_for reads
        name = "vessel_2.vessel_sim"

    env = setup.env_for("vessel_2", Child())  # type: ignore[arg-type]
    assert env[SYNC_ROLE_ENV] == "client" and env[OFFSET_ENV] == "80.0" and env[DRIFT_ENV] == "100.0"
    assert env[T_REF_ENV] == str(10**18)
    assert setup.env_for("shore", Child())[SYNC_ROLE_ENV] == "reference"  # type: ignore[arg-type]
    assert setup.env_for("vessel_1", Child())[SYNC_ROLE_ENV] == "follow"  # type: ignore[arg-type]

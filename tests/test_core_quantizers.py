"""Quantizers of Remark 2 and eq. (44) (INTERPRETATION section 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from fleet_core.errors import QuantizerError
from fleet_core.quantizers import (
    HysteresisQuantizer,
    IdentityQuantizer,
    LogarithmicQuantizer,
    QuantizerSpec,
    StateQuantizer,
    UniformQuantizer,
)

#: (chi0, delta): the paper's Section V values, and two coarser ones whose
#: bands are wide enough to make every branch of (44) show up in a sweep.
PARAMS = [(0.02, 0.05), (0.1, 0.3), (0.5, 0.6)]


# --- an independent reference of (44), written from the printed cases ----------


def _chi(j: int, chi0: float, delta: float) -> float:
    """chi_j = rho^(1-j) chi0, rho = (1 - delta)/(1 + delta)."""
    return ((1.0 - delta) / (1.0 + delta)) ** (1 - j) * chi0


def rising_44(a: float, chi0: float, delta: float) -> float:
    """The x_dot > 0 branch of (44) at |x| = a >= 0 (a sweep that starts from 0).

    0 on [chi0/(1+d), chi0] (and below it, where a rising input from 0 has
    not left the dead zone); chi_j on (chi_j, chi_j/(1-d)];
    chi_j(1+d) on (chi_j/(1-d), chi_j(1+d)/(1-d)].
    """
    if a <= chi0:
        return 0.0
    j = 1
    while True:
        c = _chi(j, chi0, delta)
        if c < a <= c / (1.0 - delta):
            return c
        if c / (1.0 - delta) < a <= c * (1.0 + delta) / (1.0 - delta):
            return c * (1.0 + delta)
        j += 1
        assert c < 10 * a, "no interval of (44) holds a"


def falling_44(a: float, chi0: float, delta: float) -> float:
    """The x_dot < 0 branch of (44) at |x| = a >= 0.

    chi_j on (chi_j/(1+d), chi_j]; chi_j(1+d) on (chi_j, chi_j/(1-d)];
    0 below chi0/(1+d).
    """
    if a < chi0 / (1.0 + delta):
        return 0.0
    j = 1
    while True:
        c = _chi(j, chi0, delta)
        if c / (1.0 + delta) < a <= c:
            return c
        if c < a <= c / (1.0 - delta):
            return c * (1.0 + delta)
        j += 1
        assert c < 10 * a, "no interval of (44) holds a"


def _boundaries(chi0: float, delta: float, top: float) -> np.ndarray:
    out = [chi0 / (1.0 + delta)]
    j = 1
    while _chi(j, chi0, delta) / (1.0 + delta) <= top:
        c = _chi(j, chi0, delta)
        out += [c / (1.0 + delta), c, c / (1.0 - delta), c * (1.0 + delta) / (1.0 - delta)]
        j += 1
    return np.array(sorted(out))


def _away_from_boundaries(a: np.ndarray, chi0: float, delta: float) -> np.ndarray:
    """Mask of points farther than 1e-9 (relative) from every switching threshold:
    there the printed intervals and the implementation cannot disagree by rounding."""
    b = _boundaries(chi0, delta, float(np.max(a)) * 2 + 1.0)
    idx = np.clip(np.searchsorted(b, a), 1, len(b) - 1)
    dist = np.minimum(np.abs(a - b[idx - 1]), np.abs(a - b[idx]))
    return dist > 1e-9 * np.maximum(a, chi0)


# --- hysteresis (44) ----------------------------------------------------------------


@pytest.mark.parametrize("chi0,delta", PARAMS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_hysteresis_rising_sweep_is_rising_branch(chi0, delta, sign):
    top = 60 * chi0
    a = np.linspace(0.0, top, 10_007)
    q = HysteresisQuantizer(chi0, delta)
    out = np.array([q(sign * x) for x in a])
    ok = _away_from_boundaries(a, chi0, delta)
    expected = np.array([sign * rising_44(x, chi0, delta) for x in a])
    assert ok.sum() > 0.99 * len(a)
    assert_array_equal(out[ok], expected[ok])
    # the sweep visits many distinct levels, both kinds of them
    assert len(set(out.tolist())) > 6


@pytest.mark.parametrize("chi0,delta", PARAMS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_hysteresis_falling_sweep_is_falling_branch(chi0, delta, sign):
    top = 60 * chi0
    q = HysteresisQuantizer(chi0, delta)
    # come down from far above, so the sweep is falling from its first sample on
    q(sign * 20 * top)
    a = np.linspace(top, 0.0, 10_007)
    out = np.array([q(sign * x) for x in a])
    ok = _away_from_boundaries(a, chi0, delta)
    expected = np.array([sign * falling_44(x, chi0, delta) for x in a])
    assert_array_equal(out[ok], expected[ok])
    assert out[-1] == 0.0
    assert q.memory() == 0
    # the two branches really differ on a sweep (the quantizer has hysteresis)
    rising = np.array([sign * rising_44(x, chi0, delta) for x in a])
    assert np.count_nonzero(rising[ok] != expected[ok]) > 0.5 * ok.sum()


def test_hysteresis_paper_values_by_hand():
    """chi0 = 0.02, delta = 0.05: u_1 = 0.02, u_1(1+d) = 0.021, u_2 = 0.02 * 1.05/0.95."""
    q = HysteresisQuantizer(0.02, 0.05)
    u2 = 0.02 * 1.05 / 0.95
    assert q(0.0199) == 0.0          # dead zone
    assert q(0.0201) == 0.02         # 0 -> u_1 above chi0
    assert q(0.0210) == 0.02         # still <= u_1/(1-d) = 0.021053
    assert_allclose(q(0.0211), 0.021, rtol=1e-15)   # u_1 -> u_1(1+d)
    assert_allclose(q(0.0222), u2, rtol=1e-15)      # u_1(1+d) -> u_2 above u_2 = 0.022105
    assert_allclose(q(0.0211), u2, rtol=1e-15)      # falling, still > u_2/(1+d) = 0.021053
    assert_allclose(q(0.0210), 0.021, rtol=1e-15)   # falling: u_2 -> u_1(1+d) at <= u_2/(1+d)
    assert q(0.0200) == 0.02                        # falling: <= u_1
    assert q(0.0191) == 0.02                        # holds down to u_1/(1+d) = 0.019048
    assert q(0.0190) == 0.0                         # below u_1/(1+d): dead zone


@pytest.mark.parametrize("chi0,delta", PARAMS)
def test_hysteresis_bound_outside_dead_zone_random_walk(chi0, delta):
    rng = np.random.default_rng(44)
    x = np.cumsum(rng.normal(0.0, 0.7 * chi0, 20_000))
    q = HysteresisQuantizer(chi0, delta)
    out = np.array([q(v) for v in x])
    outside = np.abs(x) > chi0
    assert outside.sum() > 1000 and (~outside).sum() > 100
    err = np.abs(out - x)
    assert np.all(err[outside] <= delta * np.abs(x[outside]) * (1 + 1e-12))
    # every non-zero output satisfies the sector bound too, and 0 only inside chi0
    nz = out != 0.0
    assert np.all(err[nz] <= delta * np.abs(x[nz]) * (1 + 1e-12))
    assert np.all(np.abs(x[~nz]) <= chi0)
    assert np.all(np.sign(out[nz]) == np.sign(x[nz]))
    assert all(q.in_output_set(v) for v in out)


@pytest.mark.parametrize("chi0,delta", PARAMS)
def test_hysteresis_small_oscillation_inside_a_band_never_switches(chi0, delta):
    eps = 1e-9
    for j in (1, 2, 5):
        c = _chi(j, chi0, delta)
        # level chi_j holds on [chi_j/(1+d), chi_j/(1-d)] (open below for j > 1)
        q = HysteresisQuantizer(chi0, delta)
        assert q(c * (1 + eps)) == pytest.approx(c, rel=1e-15)
        code = q.memory()
        lo, hi = c / (1 + delta) * (1 + eps), c / (1 - delta) * (1 - eps)
        for x in np.concatenate([np.linspace(lo, hi, 200), np.linspace(hi, lo, 200)] * 5):
            assert q(x) == pytest.approx(c, rel=1e-15)
        assert q.memory() == code
        # level chi_j(1+d) holds on (chi_j, chi_(j+1)]
        q = HysteresisQuantizer(chi0, delta)
        assert q(c / (1 - delta) * (1 + eps)) == pytest.approx(c * (1 + delta), rel=1e-15)
        code = q.memory()
        lo, hi = c * (1 + eps), _chi(j + 1, chi0, delta) * (1 - eps)
        for x in np.concatenate([np.linspace(lo, hi, 200), np.linspace(hi, lo, 200)] * 5):
            assert q(x) == pytest.approx(c * (1 + delta), rel=1e-15)
        assert q.memory() == code
    # the dead zone: a fresh quantizer stays at 0 for |x| <= chi0
    q = HysteresisQuantizer(chi0, delta)
    for x in np.sin(np.linspace(0, 40, 400)) * chi0:
        assert q(x) == 0.0
    assert q.memory() == 0


@pytest.mark.parametrize("chi0,delta", PARAMS)
def test_hysteresis_large_jump_lands_on_the_right_level(chi0, delta):
    rng = np.random.default_rng(7)
    targets = rng.uniform(1.5 * chi0, 500 * chi0, 200)
    targets = targets[_away_from_boundaries(targets, chi0, delta)]
    for a in targets:
        for sign in (1.0, -1.0):
            q = HysteresisQuantizer(chi0, delta)       # from 0
            assert q(sign * a) == sign * rising_44(a, chi0, delta)
            q = HysteresisQuantizer(chi0, delta)       # from a small non-zero level
            q(sign * 1.01 * chi0)
            assert q(sign * a) == sign * rising_44(a, chi0, delta)
            q = HysteresisQuantizer(chi0, delta)       # down from far above
            q(sign * 2000 * chi0)
            assert q(sign * a) == sign * falling_44(a, chi0, delta)


@pytest.mark.parametrize("chi0,delta", PARAMS)
def test_hysteresis_sign_change_walks_through_zero(chi0, delta):
    a = 37.3 * chi0
    assert _away_from_boundaries(np.array([a]), chi0, delta).all()
    q = HysteresisQuantizer(chi0, delta)
    assert q(a) > 0
    # jump to the other side: down through the dead zone, then up from 0 there
    assert q(-a) == -rising_44(a, chi0, delta)
    assert q.memory() < 0
    assert q(a) == rising_44(a, chi0, delta)
    # to just inside chi0 on the other side: ends in the dead zone
    assert q(-0.99 * chi0) == 0.0
    assert q.memory() == 0
    # from u_1, a small sign change within |x| <= chi0 also ends at 0
    q = HysteresisQuantizer(chi0, delta)
    assert q(1.001 * chi0) == chi0
    assert q(-0.999 * chi0) == 0.0
    assert q(-1.001 * chi0) == -chi0
    assert q(0.0) == 0.0


def test_hysteresis_memory_save_restore_reproduces_outputs():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(0.0, 0.05, 4000))
    q1 = HysteresisQuantizer(0.02, 0.05)
    first = [q1(v) for v in x[:2000]]
    saved = q1.memory()
    assert saved != 0
    rest1 = [q1(v) for v in x[2000:]]
    q2 = HysteresisQuantizer(0.02, 0.05)
    q2.restore(saved)
    assert q2.memory() == saved
    rest2 = [q2(v) for v in x[2000:]]
    assert rest1 == rest2
    assert q1.memory() == q2.memory()
    # without the memory a fresh quantizer differs somewhere on this walk
    q3 = HysteresisQuantizer(0.02, 0.05)
    assert [q3(v) for v in x[2000:]] != rest1
    assert len(set(first)) > 5
    # level_value agrees with the output after restore
    assert q2.level_value(q2.memory()) == rest2[-1]
    q2.reset()
    assert q2.memory() == 0 and q2(0.5 * 0.02) == 0.0


def test_hysteresis_restore_rejects_non_int():
    q = HysteresisQuantizer(0.02, 0.05)
    with pytest.raises(QuantizerError, match="int level code"):
        q.restore(1.5)  # type: ignore[arg-type]
    with pytest.raises(QuantizerError, match="int level code"):
        q.restore(True)
    # a restored high level grows the level table on demand
    q.restore(41)
    assert_allclose(q(q.level_value(41)), q.level_value(41), rtol=0)


def test_state_quantizer_memory_round_trip():
    spec = QuantizerSpec("hysteresis", chi0=0.02, delta=0.05)
    sq = StateQuantizer([spec] * 6)
    rng = np.random.default_rng(11)
    walk = np.cumsum(rng.normal(0, 0.05, (300, 6)), axis=0)
    for row in walk[:150]:
        sq(tuple(row[:3]), tuple(row[3:]))
    mem = sq.memory()
    assert len(mem) == 6 and all(isinstance(m, int) for m in mem)
    a = [sq(tuple(r[:3]), tuple(r[3:])) for r in walk[150:]]
    sq2 = StateQuantizer([spec] * 6)
    sq2.restore(mem)
    b = [sq2(tuple(r[:3]), tuple(r[3:])) for r in walk[150:]]
    assert a == b
    with pytest.raises(QuantizerError, match="expected 6 level codes"):
        sq2.restore([0] * 5)
    with pytest.raises(QuantizerError, match="expected 6 component specs"):
        StateQuantizer([spec] * 5)
    sq2.reset()
    assert sq2.memory() == [0] * 6


def test_hysteresis_in_output_set():
    chi0, d = 0.02, 0.05
    q = HysteresisQuantizer(chi0, d)
    rng = np.random.default_rng(5)
    outs = {q(v) for v in np.cumsum(rng.normal(0, 0.1, 3000))}
    assert len(outs) > 20
    assert all(q.in_output_set(v) for v in outs)
    for j in (1, 2, 3, 10, 40):
        c = _chi(j, chi0, d)
        assert q.in_output_set(c) and q.in_output_set(-c)
        assert q.in_output_set(q.level_value(2 * j)) and q.in_output_set(-q.level_value(2 * j))
        assert_allclose(q.level_value(2 * j), c * (1 + d), rtol=1e-15)
        assert not q.in_output_set(c * 1.01)
        assert not q.in_output_set(c * (1 + d) * 1.001)
        assert not q.in_output_set(-c * 0.99)
    assert q.in_output_set(0.0)
    assert not q.in_output_set(0.0105)
    assert not q.in_output_set(0.03)


# --- logarithmic ----------------------------------------------------------------------


@pytest.mark.parametrize("u_min,delta", PARAMS + [(1e-3, 0.01)])
def test_logarithmic_intervals_including_boundaries(u_min, delta):
    """q(x) = sign(x) u_j for u_j/(1+d) < |x| <= u_j/(1-d); 0 for |x| <= u_min/(1+d).

    Consecutive intervals touch (u_j/(1+d) = u_(j-1)/(1-d) in exact arithmetic);
    in floating point the two printed expressions of that one boundary may
    differ by an ulp, and the quantizer resolves it by the upper, inclusive,
    bound u_(j-1)/(1-d).
    """
    q = LogarithmicQuantizer(u_min, delta)
    rho = (1 - delta) / (1 + delta)
    z = u_min / (1 + delta)
    assert q(z) == 0.0 and q(-z) == 0.0
    assert q(math.nextafter(z, math.inf)) == u_min
    assert q(-math.nextafter(z, math.inf)) == -u_min
    assert q(0.0) == 0.0 and q(0.5 * z) == 0.0
    for j in range(1, 60):
        uj = u_min * rho ** (1 - j)
        up = uj / (1 - delta)
        lo = uj / (1 + delta)
        assert q(up) == uj and q(-up) == -uj                       # upper bound belongs to u_j
        assert q(math.nextafter(up, math.inf)) == u_min * rho ** (-j)  # just above: u_(j+1)
        assert q(0.5 * (lo + up)) == uj
        assert q(lo * (1 + 1e-12)) == uj
        if j > 1:
            prev = u_min * rho ** (2 - j)
            assert q(lo * (1 - 1e-12)) == prev
            assert q(lo) == (prev if lo <= prev / (1 - delta) else uj)


@pytest.mark.parametrize("u_min,delta", PARAMS)
def test_logarithmic_bound_random(u_min, delta):
    rng = np.random.default_rng(2024)
    x = rng.choice([-1.0, 1.0], 20_000) * np.exp(rng.uniform(np.log(u_min / 3), np.log(1e4 * u_min), 20_000))
    q = LogarithmicQuantizer(u_min, delta)
    out = np.array([q(v) for v in x])
    live = np.abs(x) > u_min / (1 + delta)
    assert live.sum() > 15_000
    assert np.all(np.abs(out[live] - x[live]) <= delta * np.abs(x[live]) * (1 + 1e-12))
    assert np.all(out[~live] == 0.0)
    assert np.all(np.sign(out[live]) == np.sign(x[live]))
    assert all(q.in_output_set(v) for v in out)
    # memoryless: the same input always gives the same output, in any order
    assert [q(v) for v in x[::-1]] == out[::-1].tolist()


def test_logarithmic_in_output_set_excludes_hysteresis_levels():
    q = LogarithmicQuantizer(0.02, 0.05)
    assert q.in_output_set(0.02) and q.in_output_set(-0.02 * 1.05 / 0.95)
    assert not q.in_output_set(0.021)       # u_1 (1 + delta): a hysteresis level only
    assert not q.in_output_set(0.05)
    assert q.memory() == 0
    with pytest.raises(QuantizerError, match="no memory"):
        q.restore(3)


# --- uniform, identity --------------------------------------------------------------


@pytest.mark.parametrize("step", [0.01, 0.25, 3.0])
def test_uniform_bound_random(step):
    rng = np.random.default_rng(99)
    x = rng.uniform(-100 * step, 100 * step, 20_000)
    q = UniformQuantizer(step)
    out = np.array([q(v) for v in x])
    assert np.all(np.abs(out - x) <= step / 2 * (1 + 1e-12))
    assert_allclose(out / step, np.round(out / step), atol=1e-9)
    assert all(q.in_output_set(v) for v in out)
    assert not q.in_output_set(0.5 * step)
    assert not q.in_output_set(1.3 * step)


def test_uniform_values_by_hand():
    q = UniformQuantizer(0.5)
    assert q(0.74) == 0.5 and q(0.76) == 1.0 and q(-1.3) == -1.5
    assert q(0.25) == 0.0 and q(0.75) == 1.0          # round half to even
    assert q.memory() == 0
    with pytest.raises(QuantizerError, match="no memory"):
        q.restore(1)


def test_identity():
    q = IdentityQuantizer()
    assert q(0.123) == 0.123 and q(-7.0) == -7.0
    assert q.in_output_set(1e300) and not q.in_output_set(math.nan)
    assert q.memory() == 0
    with pytest.raises(QuantizerError, match="no memory"):
        q.restore(2)


# --- parameters ---------------------------------------------------------------------


@pytest.mark.parametrize("delta", [0.0, 1.0, -0.1, 1.5, math.nan])
def test_invalid_delta(delta):
    with pytest.raises(QuantizerError, match=r"delta: must lie in \(0, 1\)"):
        HysteresisQuantizer(0.02, delta)
    with pytest.raises(QuantizerError, match=r"delta: must lie in \(0, 1\)"):
        LogarithmicQuantizer(0.02, delta)


@pytest.mark.parametrize("value", [0.0, -0.02, math.nan, math.inf])
def test_invalid_chi0_u_min_step(value):
    with pytest.raises(QuantizerError, match="chi0: must be > 0"):
        HysteresisQuantizer(value, 0.05)
    with pytest.raises(QuantizerError, match="u_min: must be > 0"):
        LogarithmicQuantizer(value, 0.05)
    with pytest.raises(QuantizerError, match="step: must be > 0"):
        UniformQuantizer(value)
    with pytest.raises(QuantizerError, match="chi0: must be > 0"):
        QuantizerSpec("hysteresis", chi0=value, delta=0.05).build()


def test_spec_build_kinds():
    assert isinstance(QuantizerSpec("identity").build(), IdentityQuantizer)
    assert isinstance(QuantizerSpec("uniform", step=0.1).build(), UniformQuantizer)
    assert isinstance(QuantizerSpec("logarithmic", u_min=0.1, delta=0.2).build(), LogarithmicQuantizer)
    h = QuantizerSpec("hysteresis", chi0=0.02, delta=0.05).build()
    assert isinstance(h, HysteresisQuantizer) and h.chi0 == 0.02 and h.delta == 0.05
    with pytest.raises(QuantizerError, match="kind: unknown 'fancy'"):
        QuantizerSpec("fancy").build()
    # QuantizerError is also a ValueError
    with pytest.raises(ValueError):
        UniformQuantizer(-1.0)


def test_out_of_range_inputs_raise_quantizer_error_and_keep_state():
    """inf, or a magnitude whose next level would overflow a float: a clear
    QuantizerError (it used to be a bare OverflowError), and the quantizer
    keeps working afterwards."""
    h = HysteresisQuantizer(0.02, 0.05)
    before = h(0.5)
    code = h.memory()
    for x in (math.inf, -math.inf, 1e308):
        with pytest.raises(QuantizerError, match="input out of range"):
            h(x)
        assert h.memory() == code
    assert len(h._value) == len(h._upper) == len(h._lower)   # tables still aligned
    assert h(0.5) == before
    assert_allclose(h(1e300), 1e300, rtol=0.05)               # huge but representable: fine
    log = LogarithmicQuantizer(0.02, 0.05)
    for x in (math.inf, -1e308):
        with pytest.raises(QuantizerError, match="input out of range"):
            log(x)
    assert_allclose(log(1e300), 1e300, rtol=0.05)
    # NaN: memoryless gives 0, hysteresis holds its output
    assert log(math.nan) == 0.0
    assert h(math.nan) == h(1e300)
    for q in (h, log):
        assert not q.in_output_set(math.inf)
        assert not q.in_output_set(math.nan)
        assert not q.in_output_set(1e308)


def test_fleet_quantizer_lanes_match_the_component_quantizers_bitwise():
    """fleet_core.lanes.FleetQuantizer (the fast path and the bisected walks on lanes) against the
    one-component objects: random walks, jumps across many levels, sign changes, exact thresholds."""
    import numpy as np

    from fleet_core.lanes import FleetQuantizer
    from fleet_core.quantizers import QuantizerSpec, StateQuantizer

    rng = np.random.default_rng(7)
    h1 = QuantizerSpec("hysteresis", chi0=0.02, delta=0.05)
    h2 = QuantizerSpec("hysteresis", chi0=0.5, delta=0.3)
    specs = [[h1] * 6, [h1, h2, h1, h2, h1, h2], [QuantizerSpec("identity")] * 3 + [h2] * 3,
             [QuantizerSpec("uniform", step=0.1)] * 3 + [QuantizerSpec("logarithmic", u_min=0.02, delta=0.05)] * 3]
    specs = specs * 3
    ref = [StateQuantizer(s) for s in specs]
    lanes = FleetQuantizer([StateQuantizer(s) for s in specs], [f"f{i}" for i in range(len(specs))])
    table = StateQuantizer([h1] * 6).parts[0]
    table._grow(200)
    thresholds = np.array(table._upper[1:] + table._lower[1:] + table._value[1:])
    z = rng.normal(0, 0.3, (6, len(specs)))
    moves = 0
    for k in range(3000):
        kind = k % 5
        if kind == 0:
            z = z + rng.normal(0, 0.01, z.shape)               # small steps: mostly the fast path
        elif kind == 1:
            z = rng.normal(0, 10.0, z.shape) * rng.choice([0.0, 1e-3, 1.0, 30.0], z.shape)   # jumps, zeros
        elif kind == 2:
            z = -z                                             # every sign at once
        elif kind == 3:
            z = rng.choice(thresholds, z.shape) * rng.choice([-1.0, 1.0], z.shape)   # exactly on a threshold
        else:
            z = z * rng.uniform(0.5, 1.5, z.shape)
        got = lanes(z.copy(), k, k * 0.01)
        want = np.empty_like(z)
        for i, q in enumerate(ref):
            qe, qv = q(tuple(z[:3, i].tolist()), tuple(z[3:, i].tolist()))
            want[:, i] = qe + qv
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), k
        moves += int(np.count_nonzero(got != 0))
    assert lanes.memory() == [q.memory() for q in ref]
    assert moves > 10000


@pytest.mark.parametrize("huge", [1e300, float("inf"), 1e200])
def test_fleet_quantizer_lanes_raise_where_the_component_quantizers_do(huge):
    """A sample beyond the largest level a float holds: the same follower, step and message."""
    import numpy as np

    from fleet_core.errors import DivergenceError, QuantizerError
    from fleet_core.lanes import FleetQuantizer
    from fleet_core.quantizers import QuantizerSpec, StateQuantizer

    spec = [QuantizerSpec("hysteresis", chi0=0.02, delta=0.05)] * 6
    names = [f"f{i}" for i in range(4)]
    ref = [StateQuantizer(spec) for _ in names]
    lanes = FleetQuantizer([StateQuantizer(spec) for _ in names], names)
    rng = np.random.default_rng(3)
    outcomes = []
    for k in range(40):
        z = rng.normal(0, 1.0, (6, 4)) * 10.0 ** (k // 4)    # ever larger: the tables grow on the way
        if k == 30:
            z[4, 2] = huge
        want = None
        try:
            for i, q in enumerate(ref):
                try:
                    q(tuple(z[:3, i].tolist()), tuple(z[3:, i].tolist()))
                except QuantizerError as exc:
                    raise DivergenceError(f"{names[i]}: quantizer at step {k} (t = {k:g} s): {exc}") from exc
        except DivergenceError as exc:
            want = str(exc)
        try:
            lanes(z, k, float(k))
            got = None
        except DivergenceError as exc:
            got = str(exc)
        assert got == want, k
        outcomes.append(want)
        if want:
            break
    if huge > 1e250:
        assert outcomes[-1] is not None and "overflows a float" in outcomes[-1]
    else:  # 1e200: a walk of about 4,600 levels, tables grown on the way, no error
        assert outcomes == [None] * 40


# --- the table of kinds (fleet_core.quantizers.QUANTIZER_KINDS): every kind, end to end ---------------------

from fleet_core.quantizers import QUANTIZER_FIELDS, QUANTIZER_KINDS  # noqa: E402

KIND_NAMES = list(QUANTIZER_KINDS)


def _with_quantizer(scenario, section):  # type: ignore[no-untyped-def]
    from fleet_core.scenario import parse_scenario

    doc = dict(scenario.document)
    doc["quantizer"] = section
    return parse_scenario(doc)


@pytest.mark.parametrize("name", KIND_NAMES)
def test_every_kind_parses_simulates_and_round_trips_through_the_node_parameters(name, paper_scenario):
    """Each registered kind, with its example values: the scenario section, an in-process run, the quantizer
    node's flat parameters (derived from the table) and back, and the memory a resumed node would restore."""
    from fleet_core import params as P
    from fleet_core.simulator import simulate

    kind = QUANTIZER_KINDS[name]
    assert set(kind.example) == {f.name for f in kind.fields}
    sc = _with_quantizer(paper_scenario, {"kind": name, **kind.example})
    assert all(s.kind == name and dict(s.values) == kind.example for s in sc.followers[0].quantizer)
    run = simulate(sc, steps=300)
    assert np.all(np.isfinite(run["q_eta"])) and np.all(np.isfinite(run["q_vbar"]))
    for i, f in enumerate(sc.followers):
        flat = P.quantizer_parameters(sc, i)
        assert {d.name for d in P.QUANTIZER_PARAMS} == set(flat), "the node declares every flat parameter"
        quant = P.quantizer_from_parameters(flat)
        assert quant.specs == f.quantizer
        # the node's quantizer gives what the simulator's gave, and every output is in its output set
        for k in range(300):
            eta, vbar = tuple(run["eta"][k, i]), tuple(run["vbar"][k, i])
            qe, qv = quant(eta, vbar)  # type: ignore[arg-type]
            assert_array_equal(np.array(qe + qv).view(np.uint64),
                               np.concatenate([run["q_eta"][k, i], run["q_vbar"][k, i]]).view(np.uint64))
            assert all(p.in_output_set(v) for p, v in zip(quant.parts, qe + qv))
            if kind.resumable:
                assert quant.memory_for(qe, qv) == quant.memory()
        if not kind.resumable:
            with pytest.raises(QuantizerError):
                quant.memory_for(qe, qv)


@pytest.mark.parametrize(("name", "field"), [(k.name, f.name) for k in QUANTIZER_KINDS.values() for f in k.fields])
def test_every_field_is_checked_against_its_declared_range(name, field, paper_scenario):
    from fleet_core.errors import ParameterError, ScenarioError
    from fleet_core import params as P

    f = QUANTIZER_FIELDS[field]
    bad = (f.low - 1.0) if f.low is not None else (f.high + 1.0)
    section = {"kind": name, **QUANTIZER_KINDS[name].example, field: bad}
    with pytest.raises(ScenarioError) as err:
        _with_quantizer(paper_scenario, section)
    assert any(p == f"quantizer.{field}" and "must" in why for p, why in err.value.problems), err.value.problems
    # six values, the fourth out of range
    section[field] = [QUANTIZER_KINDS[name].example[field]] * 3 + [bad] * 3
    with pytest.raises(ScenarioError, match=rf"quantizer\.{field}"):
        _with_quantizer(paper_scenario, section)
    # and the node's parameters refuse it, naming the parameter and the component
    flat = P.quantizer_parameters(_with_quantizer(paper_scenario, {"kind": name, **QUANTIZER_KINDS[name].example}), 0)
    flat[field] = [bad] * 6
    with pytest.raises(ParameterError, match=rf"{field}\[0\] \(eta.x\): must"):
        P.quantizer_from_parameters(flat)


def test_an_unknown_kind_cannot_pass_any_boundary(paper_scenario):
    from fleet_core.errors import ParameterError, ScenarioError
    from fleet_core import params as P

    with pytest.raises(ScenarioError, match="unknown 'zoomy', expected one of: " + ", ".join(KIND_NAMES)):
        _with_quantizer(paper_scenario, {"kind": "zoomy"})
    flat = P.quantizer_parameters(paper_scenario, 0)
    flat["kind"] = "zoomy"
    with pytest.raises(ParameterError, match="kind: unknown 'zoomy'"):
        P.quantizer_from_parameters(flat)
    with pytest.raises(QuantizerError, match="unknown 'zoomy'"):
        QuantizerSpec("zoomy").build()
    with pytest.raises(QuantizerError, match="expected the fields"):
        QuantizerSpec("uniform", chi0=0.1).build()


# --- the zooming quantizer (Brockett-Liberzon) ----------------------------------------------------------------


def _zoom_reference(xs, step_min, levels, zoom, zoom_steps):
    """The zooming rules written out independently: steps from powers, the zoom from n alone."""
    j, out = zoom_steps, []
    for x in xs:
        s = step_min * zoom ** j
        n = max(-levels, min(levels, round(x / s)))
        out.append((s * n, j))
        if abs(n) == levels:
            j = min(j + 1, zoom_steps)
        elif 2 * zoom * abs(n) <= levels:
            j = max(j - 1, 0)
    return out


def test_zooming_follows_the_rules_and_bounds_its_error():
    from fleet_core.quantizers import ZoomingQuantizer

    rng = np.random.default_rng(7)
    # a signal that is captured, shrinks to 0, jumps out of range and back: every rule fires
    xs = np.concatenate([np.linspace(3.0, 0.0, 200), rng.normal(0, 0.01, 100), [40.0] * 20,
                         np.linspace(-5.0, 5.0, 300)]).tolist()
    q = ZoomingQuantizer(0.01, 8, 2.0, 6)  # zoom factors are powers of 2: the reference's steps are exact
    ref = _zoom_reference(xs, 0.01, 8, 2.0, 6)
    zoomed_in = zoomed_out = saturated = 0
    j_prev = 6
    for x, (want, j) in zip(xs, ref):
        assert q.zoom_steps - q.memory() == j
        got = q(x)
        assert got == want
        s = q.steps[j]
        if abs(x) <= 8.5 * s:  # not saturated: the uniform bound of the current step
            assert abs(got - x) <= s / 2 + 1e-15
        else:
            saturated += 1
            assert abs(got) == 8 * s
        assert q.in_output_set(got)
        j_now = q.zoom_steps - q.memory()
        zoomed_in += j_now < j_prev
        zoomed_out += j_now > j_prev
        j_prev = j_now
    assert zoomed_in and zoomed_out and saturated
    # near 0 it is the finest uniform quantizer: q(x) = 0.01 round(x / 0.01)
    for _ in range(10):
        q(0.0)
    assert q.memory() == 6 and q(0.034) == 0.01 * 3
    assert not q.in_output_set(0.035) and not q.in_output_set(0.01 * 9) and q.in_output_set(0.64 * 8)


def test_zooming_memory_restores_and_cannot_be_guessed_from_an_output():
    from fleet_core.quantizers import ZoomingQuantizer

    a = ZoomingQuantizer(0.001, 64, 2.0, 12)
    xs = [math.sin(0.01 * k) * 3 for k in range(500)]
    for x in xs[:250]:
        a(x)
    b = ZoomingQuantizer(0.001, 64, 2.0, 12)
    b.restore(a.memory())
    assert [a(x) for x in xs[250:]] == [b(x) for x in xs[250:]]
    b.reset()
    assert b.memory() == 0  # fresh: zoomed out
    with pytest.raises(QuantizerError, match="zoom-in count in 0..12"):
        b.restore(13)
    with pytest.raises(QuantizerError, match="does not follow from its output"):
        b.memory_after(0.0)
    for bad, match in (((0.0, 8, 2.0, 4), "step_min"), ((0.1, 0, 2.0, 4), "levels"), ((0.1, 8, 1.0, 4), "zoom"),
                       ((0.1, 8, 2.0, 65), "zoom_steps"), ((1e300, 8, 1e10, 60), "overflows")):
        with pytest.raises(QuantizerError, match=match):
            ZoomingQuantizer(*bad)


def test_zooming_tracks_the_paper_example_as_lanes_and_one_by_one(paper_scenario):
    """A whole run: the lanes (a fleet stepped at once) give the same bits as the followers one by one, and
    with 64 levels the fleet tracks the leader at least as closely as the paper's hysteresis quantizer."""
    from fleet_core.simulator import simulate

    zoom = _with_quantizer(paper_scenario, {"kind": "zooming", "step_min": 0.001, "levels": 64, "zoom": 2.0,
                                            "zoom_steps": 12})
    steps = 3000
    one, lanes = simulate(zoom, steps=steps, lanes=False), simulate(zoom, steps=steps, lanes=True)
    for name in ("eta", "q_eta", "q_vbar", "tau"):
        assert_array_equal(one[name].view(np.uint64), lanes[name].view(np.uint64))
    assert one.quantizer_memory == lanes.quantizer_memory
    paper = simulate(paper_scenario, steps=steps)

    def rms(run):
        e = run["eta"][steps // 2:] - run["p0"][steps // 2:, None, :]
        return float(np.sqrt((e ** 2).mean()))

    assert rms(one) <= rms(paper)

"""The tests' ROS_DOMAIN_IDs (ros_harness.DomainPool, behind claim_domain and the ros_domain fixture): one per
owner, never shared, locked machine-wide, and a clear error when none is left. Pure Python: no ROS graph."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet_bringup.domain_lock import MAX_DOMAIN, RUN_DOMAINS, try_lock
from ros_harness import TEST_DOMAINS, DomainPool, DomainsExhausted


def test_the_same_owner_gets_the_same_domain_and_distinct_owners_distinct_ones() -> None:
    pool = DomainPool([7, 8, 9])
    a, b = pool.claim("tests/test_a.py::test_x"), pool.claim("tests/test_a.py::test_y")
    assert (a, b) == (7, 8)
    assert pool.claim("tests/test_a.py::test_x") == a
    assert pool.claim("tests/test_a.py::test_x#2") == 9  # a test's second domain: a second owner


def test_an_exhausted_pool_names_the_owner_and_the_pool() -> None:
    pool = DomainPool([1, 2, 3, 200])
    for i in range(4):
        pool.claim(f"t{i}")
    with pytest.raises(DomainsExhausted, match=r"^late: no ROS_DOMAIN_ID left in the tests' pool 1\.\.3, 200: "
                                               r"4 handed out in this session$"):
        pool.claim("late")
    assert pool.claim("t0") == 1  # what was handed out stays


def test_a_domain_another_process_holds_is_skipped_and_a_claimed_one_is_held(tmp_path: Path) -> None:
    other = try_lock(11, tmp_path)  # a run (or another pytest session) on 11
    assert other is not None
    try:
        pool = DomainPool([10, 11, 12], lock_dir=tmp_path)
        assert [pool.claim("a"), pool.claim("b")] == [10, 12]
        assert try_lock(10, tmp_path) is None and try_lock(12, tmp_path) is None  # held for the session
        with pytest.raises(DomainsExhausted, match=r"2 handed out in this session, 1 held by other processes \(11\)"):
            pool.claim("c")
    finally:
        other.close()


def test_the_tests_pool_is_valid_and_leaves_0_and_the_run_s_default_domains_for_last() -> None:
    assert 0 not in TEST_DOMAINS and len(set(TEST_DOMAINS)) == len(TEST_DOMAINS) == MAX_DOMAIN
    assert all(1 <= d <= MAX_DOMAIN for d in TEST_DOMAINS)
    assert TEST_DOMAINS[-len(RUN_DOMAINS):] == tuple(RUN_DOMAINS)  # a run without --domain picks from these
    with pytest.raises(ValueError, match="0..232"):
        DomainPool([5, MAX_DOMAIN + 1])
    with pytest.raises(ValueError):
        DomainPool([5, 5])

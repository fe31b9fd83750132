"""Stamps <-> step indices, and what every message of the fleet shares: the world frame, the type name,
the error of a malformed one.

Every value crosses a topic as a float64 field, so the conversion is exact:
this is what makes the distributed run bit-identical to the in-process one.
The per-step values travel as serialized CDR (:mod:`fleet_ros.wire`); which
field holds which value is :mod:`fleet_core.layouts` (the one table); the
messages built as objects for RViz are :mod:`fleet_ros.visualization`.
Stamps are integer nanoseconds ``k * period_ns`` (sim time t_k).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from builtin_interfaces.msg import Time

from fleet_core.errors import FleetError
from fleet_core.layouts import WORLD

WORLD_FRAME = WORLD  # fleet_core.layouts: the frame of every pose of the fleet


class MessageError(FleetError, ValueError):
    """A received message is malformed (non-finite values, bad stamp)."""


def stamp_of(k: int, period_ns: int) -> Time:
    ns = k * period_ns
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_ns_of(stamp: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def step_of_ns(ns: int, period_ns: int) -> int:
    """Step index of a stamp [ns]; raises MessageError if it is not a multiple of T."""
    k, rem = divmod(ns, period_ns)
    if rem:
        raise MessageError(f"stamp {ns // 1_000_000_000}.{ns % 1_000_000_000:09d} is not a multiple of the control period")
    return k


def lockstep_step(stamp_ns: int, period_ns: int, what: str, log: Callable[[str], None], *,
                  current: int | None = None, exact: bool = False, first: int = 0) -> int | None:
    """The lockstep stamp guard: step k of a message stamped t_k = k T, or None when it is to be ignored.

    A stamp that is no multiple of T is logged (``ignored <what>: ...``) and ignored; a step before
    ``first`` is history replayed to a resumed node (ignored silently); with ``current``, a step before it
    (``exact``: any other step) is logged and ignored. The one guard of every lockstep subscriber.
    """
    try:
        k = step_of_ns(stamp_ns, period_ns)
    except MessageError as exc:
        log(f"ignored {what}: {exc}")
        return None
    if k < first:
        return None
    if current is not None and (k != current if exact else k < current):
        log(f"ignored {what} for step {k}: " + (f"expected step {current}" if exact else f"step {current} is under way"))
        return None
    return k


def type_name(msg_type: Any) -> str:
    """``pkg/msg/Name`` of a generated message class (e.g. geometry_msgs/msg/Vector3Stamped)."""
    return f"{msg_type.__module__.split('.', 1)[0]}/msg/{msg_type.__name__}"


def message_class(msgtype: str) -> Any:
    """The generated class of ``pkg/msg/Name``: the inverse of :func:`type_name`."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)

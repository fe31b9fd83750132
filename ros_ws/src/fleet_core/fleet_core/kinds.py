"""Tables of kinds and declared fields: the one place a kind of anything is registered.

A *kind* (of quantizer, fault, send mode, trajectory, integrator ...) is one
registered record (a class or a frozen dataclass with a ``name``) that
carries its fields, their validation, its description and its behaviour.
:class:`Kinds` is the table of one concept: the scenario parser, the flat ROS
parameters, the nodes' declared parameters and the generated docs tables
(tools/gen_docs.py) all read it, so a new kind is one entry, and an unknown
kind is refused where it enters (:meth:`Kinds.lookup`), never dispatched to an
``else:`` branch.

A :class:`Field` declares one field of a kind or a section: its name, unit,
default, range and meaning. Its range check (:meth:`Field.problem`) is the
one the scenario parser reports and the one the ROS parameter descriptors get
(:meth:`Field.bounds`).

The tables, and what a new kind costs (one module, its tests, then
``python tools/gen_docs.py --write``):

* quantizer: a class and its :class:`~fleet_core.quantizers.QuantizerKind` in
  fleet_core/quantizers.py (the quantizer node's parameters follow);
* fault: a :class:`~fleet_core.faults.FaultKind` in fleet_core/faults.py naming
  an existing action (a new *action* also needs its handler in
  fleet_bringup/fault_actions.py; a per-host emulation such as a clock offset
  is a ``HostSettings`` group, read where the bring-up sets that up);
* send mode: a :class:`~fleet_core.communication.SendMode` in fleet_core/communication.py;
* leader trajectory: a class and its :class:`~fleet_core.leader.TrajectoryKind`
  in fleet_core/leader.py; disturbance: a :class:`~fleet_core.signals.SignalKind`
  in fleet_core/signals.py; integrator: an
  :class:`~fleet_core.integrators.IntegratorKind` in fleet_core/integrators.py.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar


@dataclass(frozen=True)
class Field:
    """One declared field: a number (``integer`` for whole numbers), in a range, with a unit and a meaning.

    ``low`` / ``high`` bound it (None: unbounded), open where ``low_open`` /
    ``high_open``. ``default`` is the value a flat ROS parameter starts from
    where nothing sets it (a scenario field without a default is required).
    """

    name: str
    description: str
    default: float | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    unit: str = ""
    #: 0: a number; n: n numbers, each in the range
    size: int = 0
    #: the closed range a ROS parameter descriptor enforces where the field's own is open or unbounded (the
    #: field's check stays exact: the node rebuilds its configuration through it)
    ros_range: tuple[float, float] | None = None

    def range_text(self) -> str:
        """``> 0``, ``in (0, 1)``, ``>= 1`` ...: the range as the docs and the errors write it."""
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            return f"in {'(' if self.low_open else '['}{lo:g}, {hi:g}{')' if self.high_open else ']'}"
        if lo is not None:
            return f"{'>' if self.low_open else '>='} {lo:g}"
        if hi is not None:
            return f"{'<' if self.high_open else '<='} {hi:g}"
        return ""

    def problem(self, value: float) -> str | None:
        """Why ``value`` is not a valid value of this field (None: it is)."""
        if not math.isfinite(value):
            return f"must be finite, got {value}"
        if self.integer and value != int(value):
            return f"must be a whole number, got {value}"
        lo, hi = self.low, self.high
        bad = ((lo is not None and (value < lo or (self.low_open and value == lo)))
               or (hi is not None and (value > hi or (self.high_open and value == hi))))
        if not bad:
            return None
        text = self.range_text()
        return f"must {'lie ' + text if text.startswith('in') else 'be ' + text}, got {value}"

    def bounds(self) -> tuple[float, float] | None:
        """Closed bounds for a ROS range descriptor (an open end moves in by a tiny amount; None: unbounded)."""
        if self.ros_range is not None:
            return self.ros_range
        if self.low is None or self.high is None:
            return None
        lo = self.low if not self.low_open else (self.low + 1 if self.integer else math.nextafter(self.low, math.inf))
        hi = self.high if not self.high_open else (self.high - 1 if self.integer
                                                   else math.nextafter(self.high, -math.inf))
        return lo, hi

    def cast(self, value: float) -> float | int:
        """The value as its type: an int for an integer field."""
        return int(value) if self.integer else float(value)


class Named(Protocol):
    @property
    def name(self) -> str: ...


K = TypeVar("K", bound=Named)


class UnknownKind(KeyError):
    """A kind name that is not in its table; ``str()`` is the reason, with the kinds there are."""

    def __str__(self) -> str:
        return str(self.args[0])


class Kinds(Mapping[str, K]):
    """The table of one concept's kinds, by name, in registration order.

    It is a read-only mapping name -> record: ``name in table``, ``list(table)``
    (the names, in order), ``table[name]``; :meth:`lookup` refuses an unknown
    name with the names there are.
    """

    def __init__(self, what: str, entries: Iterable[K]) -> None:
        self.what = what
        self._by_name: dict[str, K] = {}
        for entry in entries:
            self.register(entry)

    def register(self, entry: K) -> K:
        """Add one kind (its name must be new); returns it."""
        if entry.name in self._by_name:
            raise ValueError(f"{self.what}: kind {entry.name!r} registered twice")
        self._by_name[entry.name] = entry
        return entry

    def __getitem__(self, name: str) -> K:
        return self._by_name[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._by_name)

    def __len__(self) -> int:
        return len(self._by_name)

    def __repr__(self) -> str:
        return f"Kinds({self.what!r}: {', '.join(self._by_name)})"

    def unknown(self, name: Any) -> str:
        """The reason an unknown name is refused."""
        return f"unknown {name!r}, expected one of: {', '.join(self._by_name)}"

    def lookup(self, name: Any) -> K:
        """The kind called ``name``.

        Raises:
            UnknownKind: no such kind (the message lists those there are).
        """
        if isinstance(name, str) and name in self._by_name:
            return self._by_name[name]
        raise UnknownKind(f"{self.what}: {self.unknown(name)}")


def fields_union(groups: Iterable[Iterable[Field]]) -> dict[str, Field]:
    """Every field of several kinds by name, in order of first appearance; a name declared twice must be one
    declaration (kinds share a field by sharing its :class:`Field`)."""
    out: dict[str, Field] = {}
    for group in groups:
        for f in group:
            if f.name in out and out[f.name] != f:
                raise ValueError(f"field {f.name!r} is declared twice, differently")
            out.setdefault(f.name, f)
    return out

"""What the emulated links did, as the bag holds it (``/fleet/links``, written by fleet_bringup at the end of a
multi-host run with loss or rate faults): the measured effect beside each configured fault."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fleet_core.faults import LINKS_TOPIC


@dataclass(frozen=True)
class MeasuredLink:
    """One host's link: its summary lines and the raw counters (key -> value strings, see LinkCounts.values)."""

    host: str
    lines: tuple[str, ...]
    values: dict[str, str]

    def number(self, key: str) -> float | None:
        try:
            return float(self.values[key])
        except (KeyError, ValueError):
            return None

    def loss_percent(self, direction: str) -> float | None:
        """Measured loss [%] of one direction (tx: leaving the host, rx: arriving), None without packets."""
        seen, dropped = self.number(f"loss.{direction}.packets"), self.number(f"loss.{direction}.dropped")
        return 100.0 * dropped / seen if seen and dropped is not None else None

    def carried_kbit(self, direction: str) -> float | None:
        nbytes, seconds = self.number(f"rate.{direction}.bytes"), self.number("seconds")
        return nbytes * 8 / seconds / 1000 if nbytes is not None and seconds else None


def measured_links(bag: Any) -> list[MeasuredLink]:
    """Every host's measured link of the bag's last /fleet/links message ([] when the run had none)."""
    if LINKS_TOPIC not in bag.topics:
        return []
    last = None
    for _, _, msg in bag.messages([LINKS_TOPIC]):
        last = msg
    if last is None:
        return []
    out = []
    for status in last.status:
        values = {kv.key: kv.value for kv in status.values}
        lines = tuple(x.strip() for x in str(status.message).split(";") if x.strip())
        out.append(MeasuredLink(str(status.hardware_id or values.get("host", "")), lines, values))
    return out


def link_lines(bag: Any) -> list[str]:
    """The links' measured effect (multi-host runs with loss or rate faults), for the text output."""
    measured = [line for link in measured_links(bag) for line in link.lines]
    return ["", "Links (measured at the end of the run):", *(f"  {line}" for line in measured)] if measured else []


def links_dict(bag: Any) -> dict[str, dict[str, str]]:
    """host -> the raw counters of its link (JSON output)."""
    return {link.host: link.values for link in measured_links(bag)}

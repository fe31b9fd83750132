"""Merging bags: the parts that a run's processes recorded, one each, into the run's one rosbag2 bag.

Each part is a bag of its own (``fleet_bag.BagWriter``), possibly truncated (a
process killed mid-run loses at most its open chunk). The merge streams every
part's messages in log-time order into one new bag (``heapq.merge`` over the
parts' own log-time-ordered readers: memory stays one message per part, not
the run); messages of equal log time keep the order of ``sources``, then of
their part. A topic that several parts hold (a process that was restarted
writes a new part) is one channel, with the union of the offered QoS. A topic no part holds a message of is left
out, as a subscribing recorder leaves it out.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import BagContentError
from .qos import Qos
from .reader import Bag, open_bag
from .writer import BagWriter

__all__ = ['PartSummary', 'merge_bags']


@dataclass(frozen=True)
class PartSummary:
    """What one source contributed: its messages, and where it broke off if it was cut."""

    path: Path
    messages: int
    truncated: bool
    end_ns: int | None  #: log time of its last message (None: no message)


def merge_bags(sources: Sequence[Path | str], dest: Path | str, *, metadata: Mapping[str, str] | None = None,
               attachments: Mapping[str, bytes] | None = None) -> list[PartSummary]:
    """Write every message of ``sources`` into the new bag ``dest``, in log-time order.

    ``metadata`` and ``attachments`` are the new bag's (the sources' own are
    not copied: the run's are). A topic must have one message type in all
    sources.

    Raises:
        BagError: a source is unreadable or two disagree on a topic's type;
            ``dest`` exists (nothing is written then).
    """
    bags = [open_bag(s) for s in sources]
    types: dict[str, tuple[str, str, str]] = {}
    qos: dict[str, list[Qos]] = {}
    for bag in bags:
        for name, info in bag.topics.items():
            if not info.count:  # a publisher that never published: no topic, as a subscribing recorder sees it
                continue
            known = types.setdefault(name, (info.msgtype, info.msgdef, info.type_hash))
            if known[0] != info.msgtype:
                raise BagContentError(bag.path, f'topic {name!r} has type {info.msgtype}, '
                                                f'another part has {known[0]}')
            have = qos.setdefault(name, [])
            have += [q for q in info.offered_qos if q not in have]
    with BagWriter(dest, metadata=metadata, attachments=attachments, fsync=True) as writer:
        for name, (msgtype, msgdef, type_hash) in sorted(types.items()):
            writer.add_topic(name, msgtype, qos[name], msgdef=msgdef or None, type_hash=type_hash or None)
        write = writer.write
        counts = [0] * len(bags)
        ends: list[int | None] = [None] * len(bags)

        def tagged(i: int, bag: Bag) -> Iterator[tuple[int, int, int, str, bytes]]:
            # (log time, part, position in the part): ties keep the parts' order, then each part's own
            for n, (topic, t, data) in enumerate(bag.raw_messages()):
                yield t, i, n, topic, data

        for t, i, _, topic, data in heapq.merge(*(tagged(i, b) for i, b in enumerate(bags))):
            write(topic, t, data)
            counts[i] += 1
            ends[i] = t
    return [PartSummary(b.path, counts[i], b.truncated, ends[i]) for i, b in enumerate(bags)]

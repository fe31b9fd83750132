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

__all__ = ['Collection', 'PartSummary', 'collect_parts', 'merge_bags']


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


#: a run prepared for real machines (fleet_bringup.host_run): which host holds what, the collected bag's metadata
HOSTS_FILE = 'hosts.yaml'
BAG_METADATA_FILE = 'bag_metadata.yaml'
#: each host's copy of the run directory: ``parts/<host>/<process>/`` and the host's ``parts/<host>/host.yaml``
PARTS_DIR = 'parts'
MANIFEST = 'host.yaml'
#: the metadata key that marks a bag collected from hosts' parts (collect_parts may replace such a bag)
COLLECTED_KEY = 'collected_from_hosts'


@dataclass(frozen=True)
class Collection:
    """What :func:`collect_parts` brought together: per host its parts, and which hosts are missing or cut."""

    bag: Path
    hosts: tuple[str, ...]
    found: Mapping[str, Path]
    missing: tuple[str, ...]
    cut: Mapping[str, str]
    parts: tuple[PartSummary, ...]

    @property
    def complete(self) -> bool:
        return not self.missing and not self.cut

    def lines(self) -> list[str]:
        out = [f'bag: collected {len(self.parts)} parts of {len(self.found)} of {len(self.hosts)} hosts '
               f'({sum(p.messages for p in self.parts)} messages) into {self.bag}']
        out += [f'host {h}: missing: no copy given holds its parts (parts/{h}/)' for h in self.missing]
        out += [f'host {h}: cut: {why}' for h, why in self.cut.items()]
        return out


def collect_parts(run_dir: Path | str, dirs: Sequence[Path | str]) -> Collection:
    """Merge the parts that every host recorded into its copy of the run directory (``dirs``) into
    ``run_dir/bag``; a host of ``run_dir/hosts.yaml`` that no copy holds is missing, one whose share did not
    end cleanly (no manifest, a failed status, a part its process could not close) is cut.

    Raises:
        BagError: ``run_dir`` was not prepared for hosts, two copies hold one host's parts, a part is
            unreadable, or ``run_dir/bag`` exists and was not collected from hosts' parts.
    """
    import json
    import shutil

    import yaml

    run_dir = Path(run_dir)
    try:
        hosts_doc = yaml.safe_load((run_dir / HOSTS_FILE).read_text(encoding='utf-8'))
        meta_doc = yaml.safe_load((run_dir / BAG_METADATA_FILE).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise BagContentError(run_dir, f'not a run directory prepared for hosts (run --prepare-only --hosts): '
                                       f'{exc}') from exc
    hosts = tuple(hosts_doc['hosts'])
    found: dict[str, Path] = {}
    for d in dirs:
        parts = Path(d) / PARTS_DIR
        for host_dir in sorted(parts.iterdir()) if parts.is_dir() else []:
            if not host_dir.is_dir():
                continue
            if host_dir.name not in hosts:
                raise BagContentError(host_dir, f'{host_dir.name!r} is no host of {run_dir / HOSTS_FILE}')
            if host_dir.name in found and found[host_dir.name].resolve() != host_dir.resolve():
                raise BagContentError(host_dir, f'host {host_dir.name} has parts in {found[host_dir.name]} too')
            found[host_dir.name] = host_dir
    cut: dict[str, str] = {}
    sources: list[Path] = []
    for host, host_dir in found.items():
        manifest = host_dir / MANIFEST
        if not manifest.is_file():
            cut[host] = f'its share did not finish ({manifest} is missing: the host was stopped or cut off)'
        else:
            m = yaml.safe_load(manifest.read_text(encoding='utf-8'))
            if m.get('status') != 0:
                cut[host] = f"its share ended with status {m.get('status')}: {m.get('message')}"
        sources += sorted(p for p in host_dir.iterdir() if p.is_dir())
    missing = tuple(h for h in hosts if h not in found)
    if not sources:
        raise BagContentError(run_dir, f'no part of any host in {", ".join(map(str, dirs))}')
    dest = run_dir / 'bag'
    if dest.exists():
        try:
            old = open_bag(dest).metadata
        except Exception:  # noqa: BLE001 - an unreadable bag is not one this function wrote
            old = {}
        if COLLECTED_KEY not in old:
            raise BagContentError(dest, 'exists and was not collected from hosts\' parts (remove it yourself)')
        shutil.rmtree(dest)
    metadata = {str(k): str(v) for k, v in (meta_doc.get('metadata') or {}).items()}
    attachments = {name: (run_dir / name).read_bytes() for name in meta_doc.get('attachments') or []}
    held = {f'{p.parent.name}/{p.name}': {'messages': b.message_count, 'truncated': b.truncated,
                                          'end_ns': b.end_time_ns}
            for p in sources for b in [open_bag(p)]}
    metadata['recording'] = 'parts'
    metadata[COLLECTED_KEY] = ', '.join(found)
    metadata['recording_report'] = json.dumps({'recording': 'parts', 'lost': {}, 'parts': held,
                                               'hosts_missing': list(missing), 'hosts_cut': cut})
    summary = merge_bags(sources, dest, metadata=metadata, attachments=attachments)
    for s in summary:
        if s.truncated:
            host = s.path.parent.name
            cut.setdefault(host, f'part {s.path.name} was not closed (its process was killed)')
    return Collection(dest, hosts, found, missing, cut, tuple(summary))

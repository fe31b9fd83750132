"""Reading rosbag2 MCAP bags (directories or single .mcap files): the public API.

Each MCAP file is scanned once by ``_mcap_scan.McapScan`` (mcap's stream reader plus the thin
layer it lacks: a cut tail, chunk-index offsets, a numpy view of the chunks). Messages are
then served in log-time order (:meth:`Bag.messages`, rosbags objects;
:meth:`Bag.raw_messages`, CDR bytes) or in bulk as numpy columns (:meth:`Bag.read_arrays`,
fixed-layout CDR decoded with numpy gathers in ``_cdr``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from . import _cdr
from ._mcap_scan import MSG_HEADER, McapScan
from .errors import BagContentError, BagCorruptError, BagNotFoundError
from .qos import Qos, qos_list_from_yaml, safe_load_yaml
from .typesupport import jazzy_typestore
from .writer import ROSBAG2_METADATA_NAME, RUN_METADATA_NAME

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ['Bag', 'McapFileInfo', 'TopicInfo', 'open_bag']

_I64 = np.int64


@dataclass(frozen=True)
class TopicInfo:
    """What the bag holds for one topic."""

    name: str
    msgtype: str
    count: int
    offered_qos: tuple[Qos, ...]
    type_hash: str
    serialization_format: str
    msgdef: str


@dataclass(frozen=True)
class McapFileInfo:
    """Scan result of one MCAP file."""

    path: Path
    size: int
    #: True if the file ends before its footer (killed writer) or holds a damaged record.
    truncated: bool
    #: Byte offset just past the last complete, valid record that was used.
    valid_bytes: int
    #: Why reading stopped early ('' if the file is complete).
    reason: str
    profile: str
    library: str
    chunk_count: int


def _file_info(f: McapScan) -> McapFileInfo:
    return McapFileInfo(f.path, f.size, f.truncated, f.valid_bytes, f.reason, f.profile, f.library, f.nchunks)


class Bag:
    """An opened bag. Create with :func:`open_bag`."""

    def __init__(
        self,
        path: Path,
        files: Sequence[McapScan],
        yaml_metadata: dict[str, Any] | None,
    ) -> None:
        self.path = path
        self._files = list(files)
        #: rosbag2 bag information (metadata.yaml, else the last ``rosbag2`` MCAP record).
        self.rosbag2_metadata: dict[str, Any] | None = yaml_metadata
        self._store: Typestore | None = None
        self._layouts: dict[str, _cdr.Layout] = {}
        # topic -> list of (file, channel id)
        self._chan: dict[str, list[tuple[McapScan, int]]] = {}
        types: dict[str, tuple[str, str, str, str, tuple[Qos, ...]]] = {}
        for f in self._files:
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                if schema is None:
                    raise BagCorruptError(
                        f.path, f'channel {ch.topic!r} refers to missing schema {ch.schema_id}'
                    )
                self._chan.setdefault(ch.topic, []).append((f, cid))
                if ch.topic not in types:
                    try:
                        qos = qos_list_from_yaml(ch.metadata.get('offered_qos_profiles', ''))
                    except Exception as exc:
                        raise BagCorruptError(
                            f.path, f'unparsable offered_qos_profiles of {ch.topic!r}: {exc}'
                        ) from exc
                    types[ch.topic] = (
                        schema[0], ch.metadata.get('topic_type_hash', ''), ch.encoding,
                        schema[2].decode('utf-8', 'replace'), qos,
                    )
        yaml_topics = _yaml_topics(yaml_metadata)
        self.topics: dict[str, TopicInfo] = {}
        for topic, (msgtype, thash, enc, msgdef, qos) in types.items():
            ytopic = yaml_topics.get(topic, {})
            if not qos and ytopic.get('offered_qos_profiles'):
                qos = qos_list_from_yaml(ytopic['offered_qos_profiles'])
            self.topics[topic] = TopicInfo(
                topic, msgtype,
                sum(len(f.times[cid]) for f, cid in self._chan[topic]),
                qos, thash or str(ytopic.get('type_description_hash', '')), enc, msgdef,
            )
        self.metadata: dict[str, str] = {}
        custom = (yaml_metadata or {}).get('custom_data') or {}
        if isinstance(custom, Mapping):
            self.metadata.update({str(k): str(v) for k, v in custom.items()})
        for f in self._files:
            for name, rec in f.metadata:
                if name == RUN_METADATA_NAME:
                    self.metadata.update(rec)
        self.attachments: dict[str, bytes] = {}
        for f in self._files:
            self.attachments.update(f.attachments)

    # -------------------------------------------------------------- properties
    @property
    def files(self) -> list[McapFileInfo]:
        return [_file_info(f) for f in self._files]

    @property
    def truncated(self) -> bool:
        """True if any file of the bag ends early (killed recorder) or is damaged."""
        return any(f.truncated for f in self._files)

    @property
    def truncated_at(self) -> int | None:
        """Byte offset where the valid data of the first truncated file ends."""
        for f in self._files:
            if f.truncated:
                return f.valid_bytes
        return None

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def start_time_ns(self) -> int | None:
        times = [int(f.times[c][0]) for f in self._files for c in f.times if len(f.times[c])]
        return min(times) if times else None

    @property
    def end_time_ns(self) -> int | None:
        """Log time of the last message that could be read."""
        times = [int(f.times[c][-1]) for f in self._files for c in f.times if len(f.times[c])]
        return max(times) if times else None

    def __repr__(self) -> str:
        return (
            f'Bag({str(self.path)!r}, topics={len(self.topics)}, '
            f'messages={self.message_count}, truncated={self.truncated})'
        )

    # -------------------------------------------------------------- type support
    @property
    def typestore(self) -> Typestore:
        """Jazzy type store, extended by definitions embedded in the bag when needed."""
        if self._store is None:
            self._store = jazzy_typestore()
        return self._store

    def _ensure_type(self, topic: str) -> str:
        info = self.topics[topic]
        store = self.typestore
        if info.msgtype not in store.fielddefs:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            try:
                types = get_types_from_msg(info.msgdef, info.msgtype)
            except Exception as exc:
                raise BagContentError(
                    self.path, f'cannot parse embedded definition of {info.msgtype!r}: {exc}'
                ) from exc
            if self._store is jazzy_typestore():
                self._store = get_typestore(Stores.ROS2_JAZZY)  # private copy
            assert self._store is not None
            self._store.register(types)
        return info.msgtype

    def _topic(self, topic: str) -> TopicInfo:
        try:
            return self.topics[topic]
        except KeyError:
            known = ', '.join(sorted(self.topics)) or 'none'
            raise BagContentError(
                self.path, f'topic {topic!r} is not in the bag (topics: {known})'
            ) from None

    # -------------------------------------------------------------- iteration
    def _selection(
        self, topics: Iterable[str] | None
    ) -> tuple[list[tuple[str, McapScan, int]], npt.NDArray[np.int64], npt.NDArray[np.int64],
               npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        names = list(self.topics) if topics is None else list(topics)
        for name in names:
            self._topic(name)
        sel: list[tuple[str, McapScan, int]] = []
        times, offs, keys, fidx = [], [], [], []
        file_no = {id(f): i for i, f in enumerate(self._files)}
        for name in names:
            for f, cid in self._chan[name]:
                k = len(sel)
                sel.append((name, f, cid))
                times.append(f.times[cid])
                offs.append(f.offsets[cid])
                keys.append(np.full(len(f.times[cid]), k, dtype=_I64))
                fidx.append(np.full(len(f.times[cid]), file_no[id(f)], dtype=_I64))
        if not sel:
            z = np.zeros(0, dtype=_I64)
            return sel, z, z, z, z
        t, o, k_, fi = (np.concatenate(x) for x in (times, offs, keys, fidx))
        order = np.lexsort((o, fi, t))
        return sel, t[order], o[order], k_[order], fi[order]

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
        """Yield ``(topic, log_time_ns, cdr_bytes)`` in log-time order."""
        sel, times, offs, keys, _ = self._selection(topics)
        unpack = MSG_HEADER.unpack_from
        blobs = [f.buffer for _, f, _ in sel]
        for t, o, k in zip(times.tolist(), offs.tolist(), keys.tolist(), strict=True):
            blob = blobs[k]
            length = unpack(blob, o)[1]
            yield sel[k][0], t, bytes(blob[o + MSG_HEADER.size:o + 9 + length])

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(topic, log_time_ns, message)`` in log-time order (rosbags objects)."""
        names = list(self.topics) if topics is None else list(topics)
        msgtypes = {name: self._ensure_type(name) for name in names if name in self.topics}
        store = self.typestore
        for topic, t, raw in self.raw_messages(names):
            try:
                msg = store.deserialize_cdr(raw, msgtypes[topic])
            except Exception as exc:
                raise BagCorruptError(
                    self.path, f'cannot deserialize message on {topic!r} at {t} ns: {exc}'
                ) from exc
            yield topic, t, msg

    # -------------------------------------------------------------- bulk
    def layout(self, topic: str) -> _cdr.Layout:
        msgtype = self._ensure_type(self._topic(topic).name)
        if msgtype not in self._layouts:
            self._layouts[msgtype] = _cdr.layout_of(self.typestore, msgtype)
        return self._layouts[msgtype]

    def fields(self, topic: str) -> list[str]:
        """Leaf field paths of a topic's type (usable in :meth:`read_arrays`)."""
        return [it.path for it in self.layout(topic).items]

    def read_arrays(
        self, topic: str, fields: Sequence[str]
    ) -> dict[str, npt.NDArray[Any]]:
        """Return one numpy array per requested field, messages in log-time order.

        Field names: a leaf path (``vector.x``, ``header.frame_id``) or a unique suffix
        of one (``x`` for Vector3Stamped, ``linear.x`` for TwistStamped); fixed arrays
        give 2-D arrays. Special names: ``stamp_ns`` (``header.stamp`` — or the first
        builtin_interfaces/Time field, e.g. Clock ``clock`` — as int64 ns),
        ``log_time_ns``, ``publish_time_ns``, and ``<time path>_ns`` for any Time field.

        Flat types (primitives, fixed arrays, strings) are decoded with vectorised numpy
        gathers; others fall back to deserializing every message with rosbags.
        """
        info = self._topic(topic)
        layout = self.layout(topic)
        leaf_paths = [it.path for it in layout.items]
        plan: dict[str, tuple[str, tuple[str, ...]]] = {}
        for name in fields:
            plan[name] = self._resolve(info, layout, leaf_paths, name)
        wanted = {p for kind, paths in plan.values() if kind in ('leaf', 'time') for p in paths}

        parts: dict[str, list[npt.NDArray[Any]]] = {name: [] for name in fields}
        for f, cid in self._chan[topic]:
            times = f.times[cid]
            decoded: Mapping[str, npt.NDArray[Any]] | None = None
            if wanted:
                start, length = f.data_span(cid)
                decoded = _cdr.decode(f.blob, start, length, layout, wanted)
                if decoded is None:
                    decoded = self._slow_decode(info, f, cid, start, length, wanted)
            for name, (kind, paths) in plan.items():
                if kind == 'log':
                    parts[name].append(times.copy())
                elif kind == 'pub':
                    parts[name].append(f.publish_times(cid))
                elif kind == 'time':
                    assert decoded is not None
                    sec = decoded[paths[0]].astype(np.int64)
                    nsec = decoded[paths[1]].astype(np.int64)
                    parts[name].append(sec * 1_000_000_000 + nsec)
                else:
                    assert decoded is not None
                    parts[name].append(decoded[paths[0]])
        out: dict[str, npt.NDArray[Any]] = {}
        multi = len(self._chan[topic]) > 1
        order: npt.NDArray[np.intp] | None = None
        if multi:
            order = np.argsort(
                np.concatenate([f.times[c] for f, c in self._chan[topic]]), kind='stable'
            )
        for name, arrs in parts.items():
            arr = np.concatenate(arrs) if multi else arrs[0]
            out[name] = arr[order] if order is not None else arr
        return out

    def _resolve(
        self, info: TopicInfo, layout: _cdr.Layout, leaf_paths: list[str], name: str
    ) -> tuple[str, tuple[str, ...]]:
        if name == 'log_time_ns':
            return 'log', ()
        if name == 'publish_time_ns':
            return 'pub', ()
        if name == 'stamp_ns' or name.endswith('_ns'):
            base = name[:-3]
            if name == 'stamp_ns':
                cands = [p for p in layout.time_paths if p == 'header.stamp'] or list(
                    layout.time_paths[:1]
                )
            else:
                cands = [p for p in layout.time_paths if p == base or p.endswith('.' + base)]
            if len(cands) >= 1 and (len(cands) == 1 or name == 'stamp_ns'):
                tp = cands[0]
                sec = f'{tp}.sec'
                nsec = f'{tp}.nanosec'
                if sec in leaf_paths and nsec in leaf_paths:
                    return 'time', (sec, nsec)
            if name == 'stamp_ns':
                raise BagContentError(
                    self.path, f'topic {info.name!r} ({info.msgtype}) has no time stamp field'
                )
        if name in leaf_paths:
            return 'leaf', (name,)
        matches = [p for p in leaf_paths if p.endswith('.' + name)]
        if len(matches) == 1:
            return 'leaf', (matches[0],)
        if not matches:
            raise BagContentError(
                self.path,
                f'field {name!r} not in {info.msgtype} (topic {info.name!r}); fields: '
                + ', '.join(leaf_paths),
            )
        raise BagContentError(
            self.path,
            f'field {name!r} is ambiguous in {info.msgtype} (topic {info.name!r}): '
            + ', '.join(matches),
        )

    def _slow_decode(
        self,
        info: TopicInfo,
        f: McapScan,
        cid: int,
        start: npt.NDArray[np.int64],
        length: npt.NDArray[np.int64],
        wanted: set[str],
    ) -> dict[str, npt.NDArray[Any]]:
        store = self.typestore
        blob = f.buffer
        cols: dict[str, list[Any]] = {p: [] for p in wanted}
        for s, ln in zip(start.tolist(), length.tolist(), strict=True):
            try:
                msg = store.deserialize_cdr(bytes(blob[s:s + ln]), info.msgtype)
            except Exception as exc:
                raise BagCorruptError(
                    f.path, f'cannot deserialize message on {info.name!r}: {exc}'
                ) from exc
            for p in wanted:
                val: Any = msg
                for part in p.split('.'):
                    val = getattr(val, part)
                cols[p].append(val)
        out: dict[str, npt.NDArray[Any]] = {}
        for p, vals in cols.items():
            try:
                out[p] = np.asarray(vals)
            except ValueError:
                out[p] = np.asarray(vals, dtype=object)
        return out


def _yaml_topics(meta: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for entry in (meta or {}).get('topics_with_message_count') or []:
        if isinstance(entry, Mapping):
            tm = entry.get('topic_metadata')
            if isinstance(tm, Mapping) and 'name' in tm:
                out[str(tm['name'])] = dict(tm)
    return out


def _load_yaml_metadata(path: Path) -> dict[str, Any]:
    import yaml

    try:
        doc = safe_load_yaml(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagCorruptError(path, f'unreadable metadata.yaml: {exc}') from exc
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, Mapping) else None
    if not isinstance(info, Mapping):
        raise BagCorruptError(path, 'metadata.yaml lacks rosbag2_bagfile_information')
    return dict(info)


def open_bag(path: Path | str, *, validate_crcs: bool = True) -> Bag:
    """Open a rosbag2 directory (``metadata.yaml`` + MCAP files) or a single ``.mcap``.

    A directory without metadata.yaml (recorder killed before closing) is read from its
    ``*.mcap`` files. Truncated MCAP files are read up to their last complete record
    (``Bag.truncated`` is then True, ``Bag.truncated_at``/``Bag.files`` say where).

    Raises:
        BagNotFoundError: The path (or a file metadata.yaml lists) does not exist, or the
            directory holds no MCAP file.
        BagCorruptError: A file is not MCAP (bad magic, broken header) or metadata.yaml
            is unreadable.

    """
    p = Path(path)
    if p.name == 'metadata.yaml' and p.is_file():
        p = p.parent
    if not p.exists():
        raise BagNotFoundError(p, 'bag path does not exist')
    yaml_meta: dict[str, Any] | None = None
    if p.is_dir():
        meta_path = p / 'metadata.yaml'
        if meta_path.is_file():
            yaml_meta = _load_yaml_metadata(meta_path)
            storage = yaml_meta.get('storage_identifier', 'mcap')
            if storage != 'mcap':
                raise BagContentError(
                    meta_path, f'storage {storage!r} is not supported (only mcap)'
                )
            rel = yaml_meta.get('relative_file_paths') or []
            mcaps = [p / str(r) for r in rel]
            for f in mcaps:
                if not f.is_file():
                    raise BagNotFoundError(f, 'file listed in metadata.yaml does not exist')
        else:
            mcaps = sorted(p.glob('*.mcap'), key=_split_index)
        if not mcaps:
            raise BagNotFoundError(p, 'bag directory holds no .mcap file')
    else:
        mcaps = [p]
    files = [McapScan(fp, validate_crcs=validate_crcs) for fp in mcaps]
    if yaml_meta is None:
        for mf in files:  # last 'rosbag2' record wins, like rosbag2_storage_mcap
            for name, rec in mf.metadata:
                if name == ROSBAG2_METADATA_NAME and rec.get('serialized_metadata'):
                    import yaml

                    try:
                        doc = safe_load_yaml(rec['serialized_metadata'])
                    except yaml.YAMLError:
                        continue
                    if isinstance(doc, Mapping):
                        yaml_meta = dict(doc)
    return Bag(p, files, yaml_meta)


def _split_index(path: Path) -> tuple[int, str]:
    stem = path.stem
    tail = stem.rsplit('_', 1)[-1]
    return (int(tail) if tail.isdigit() else 0, path.name)

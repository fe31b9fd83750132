"""Offered-QoS description and its rosbag2 (Jazzy, metadata version 9) serialisation.

Jazzy (rosbag2 0.26, ``rosbag2_storage/src/rosbag2_storage/qos.cpp``) encodes each
``rclcpp::QoS`` as a mapping with the keys below, in this order, policies as lower-case
strings (``rmw_qos_*_policy_to_str``) and durations as ``{sec, nsec}``. In metadata.yaml v9
``offered_qos_profiles`` is a YAML *sequence*; in the MCAP channel metadata it is the same
sequence dumped to a YAML *string* (``serialize_rclcpp_qos_vector``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal, cast

Reliability = Literal['reliable', 'best_effort', 'system_default', 'best_available', 'unknown']
Durability = Literal['volatile', 'transient_local', 'system_default', 'best_available', 'unknown']
History = Literal['keep_last', 'keep_all', 'system_default', 'unknown']
Liveliness = Literal[
    'automatic', 'manual_by_topic', 'system_default', 'best_available', 'unknown'
]

#: RMW_DURATION_INFINITE as rmw reports it for offered profiles ({sec, nsec}).
INFINITE_DURATION: tuple[int, int] = (9223372036, 854775807)

# rosbag2 metadata version <= 8 stored policies as rmw enum integers.
_V8_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_V8_RELIABILITY = {
    0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown', 4: 'best_available'
}
_V8_DURABILITY = {
    0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown', 4: 'best_available'
}
_V8_LIVELINESS = {
    0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown', 5: 'best_available'
}


@dataclass(frozen=True)
class QosSpec:
    """One offered QoS profile of a publisher (what ``ros2 bag record`` stores per topic)."""

    reliability: Reliability = 'reliable'
    durability: Durability = 'volatile'
    history: History = 'keep_last'
    depth: int = 10
    deadline: tuple[int, int] = INFINITE_DURATION
    lifespan: tuple[int, int] = INFINITE_DURATION
    liveliness: Liveliness = 'automatic'
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        if self.reliability not in _V8_RELIABILITY.values():
            raise ValueError(f'invalid reliability {self.reliability!r}')
        if self.durability not in _V8_DURABILITY.values():
            raise ValueError(f'invalid durability {self.durability!r}')
        if self.history not in _V8_HISTORY.values():
            raise ValueError(f'invalid history {self.history!r}')
        if self.liveliness not in _V8_LIVELINESS.values():
            raise ValueError(f'invalid liveliness {self.liveliness!r}')
        if self.depth < 0:
            raise ValueError(f'invalid depth {self.depth!r}')

    def to_dict(self) -> dict[str, Any]:
        """Mapping in the exact key order Jazzy writes (metadata v9)."""

        def dur(value: tuple[int, int]) -> dict[str, int]:
            return {'sec': value[0], 'nsec': value[1]}

        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': dur(self.deadline),
            'lifespan': dur(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': dur(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QosSpec:
        """Parse one profile as written by rosbag2 (v9 strings, or v8 integers)."""

        def pol(key: str, table: Mapping[int, str], default: str) -> str:
            value = data.get(key, default)
            if isinstance(value, bool):
                raise ValueError(f'invalid {key} {value!r}')
            if isinstance(value, int):
                return table.get(value, 'unknown')
            return str(value)

        def dur(key: str) -> tuple[int, int]:
            value = data.get(key)
            if not isinstance(value, Mapping):
                return INFINITE_DURATION
            return int(value.get('sec', 0)), int(value.get('nsec', 0))

        return cls(
            reliability=cast('Reliability', pol('reliability', _V8_RELIABILITY, 'reliable')),
            durability=cast('Durability', pol('durability', _V8_DURABILITY, 'volatile')),
            history=cast('History', pol('history', _V8_HISTORY, 'keep_last')),
            depth=int(data.get('depth', 0)),
            deadline=dur('deadline'),
            lifespan=dur('lifespan'),
            liveliness=cast('Liveliness', pol('liveliness', _V8_LIVELINESS, 'automatic')),
            liveliness_lease_duration=dur('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(data.get('avoid_ros_namespace_conventions')),
        )


def safe_load_yaml(text: str) -> Any:
    """``yaml.safe_load`` using libyaml's C loader when available (much faster)."""
    import yaml

    loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
    return yaml.load(text, Loader=loader)  # noqa: S506 - safe loader


@lru_cache(maxsize=256)
def _qos_from_string(text: str) -> tuple[QosSpec, ...]:
    return qos_list_from_yaml(safe_load_yaml(text))


def qos_list_from_yaml(value: object) -> tuple[QosSpec, ...]:
    """Parse ``offered_qos_profiles`` given as a YAML string (MCAP / v<=8) or a list (v9)."""
    if isinstance(value, str):
        if not value.strip():
            return ()
        return _qos_from_string(value)
    if value is None:
        return ()
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        raise ValueError(f'offered_qos_profiles is not a list: {value!r}')
    out: list[QosSpec] = []
    for item in value:
        if not isinstance(item, Mapping):
            raise ValueError(f'offered QoS profile is not a mapping: {item!r}')
        out.append(QosSpec.from_dict(item))
    return tuple(out)

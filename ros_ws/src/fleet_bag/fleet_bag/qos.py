"""Offered QoS profiles: rosbags' ``Qos`` (``rosbags.interfaces``) and its rosbag2 v9 helpers.

A profile is a :class:`rosbags.interfaces.Qos`; :func:`QosSpec` builds one from the
lower-case policy names rosbag2 writes (``reliable``, ``transient_local``, ...), with the
defaults of an rclcpp publisher. Serialisation is rosbags' ``dump_qos_v9`` (metadata.yaml
v9: a YAML *sequence*; MCAP channel metadata: the same sequence as a YAML *string*, as
rosbag2_storage_mcap stores it) and parsing is rosbags' ``parse_qos`` (v9 strings or the
integers of metadata <= v8). YAML is PyYAML (libyaml's C loader when available).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

__all__ = ['INFINITE_DURATION', 'Qos', 'QosSpec', 'qos_list_from_yaml', 'qos_v9', 'qos_yaml_string',
           'safe_load_yaml']

#: RMW_DURATION_INFINITE as rmw reports it for offered profiles ({sec, nsec}).
INFINITE_DURATION: tuple[int, int] = (9223372036, 854775807)


def _policy(enum: Any, value: str, what: str) -> Any:
    try:
        return enum.__members__[value.upper()]
    except (KeyError, AttributeError):
        raise ValueError(f'invalid {what} {value!r}') from None


def QosSpec(  # noqa: N802 - a constructor of rosbags' Qos with rosbag2's names and defaults
    reliability: str = 'reliable',
    durability: str = 'volatile',
    history: str = 'keep_last',
    depth: int = 10,
    deadline: tuple[int, int] = INFINITE_DURATION,
    lifespan: tuple[int, int] = INFINITE_DURATION,
    liveliness: str = 'automatic',
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION,
    avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """One offered QoS profile, as ``ros2 bag record`` stores it per publisher.

    Raises:
        ValueError: A policy name is not one of rosbag2's (or depth < 0).

    """
    if depth < 0:
        raise ValueError(f'invalid depth {depth!r}')
    return Qos(
        _policy(QosHistory, history, 'history'), int(depth),
        _policy(QosReliability, reliability, 'reliability'),
        _policy(QosDurability, durability, 'durability'),
        QosTime(*deadline), QosTime(*lifespan),
        _policy(QosLiveliness, liveliness, 'liveliness'),
        QosTime(*liveliness_lease_duration), bool(avoid_ros_namespace_conventions),
    )


def qos_v9(profiles: Sequence[Qos]) -> list[Any]:
    """``offered_qos_profiles`` of metadata.yaml v9 (a list of mappings, Jazzy's key order)."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return list(dump_qos_v9(list(profiles)))


def qos_yaml_string(profiles: Sequence[Qos]) -> str:
    """``offered_qos_profiles`` as rosbag2 stores it in MCAP channel metadata (a YAML string)."""
    return _qos_yaml(tuple(profiles))


@lru_cache(maxsize=256)
def _qos_yaml(profiles: tuple[Qos, ...]) -> str:
    # cached: a process registers many topics with a few profiles (PyYAML's emitter costs ~10 ms a call on a
    # loaded machine, which a respawned node pays before it can act: fleet_ros.spare)
    import yaml

    return str(yaml.safe_dump(qos_v9(profiles), sort_keys=False, default_flow_style=False)).rstrip('\n')


def safe_load_yaml(text: str) -> Any:
    """``yaml.safe_load`` using libyaml's C loader when available (much faster)."""
    import yaml

    loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
    return yaml.load(text, Loader=loader)  # noqa: S506 - safe loader


@lru_cache(maxsize=256)
def _qos_from_string(text: str) -> tuple[Qos, ...]:
    return qos_list_from_yaml(safe_load_yaml(text))


def qos_list_from_yaml(value: object) -> tuple[Qos, ...]:
    """Parse ``offered_qos_profiles`` given as a YAML string (MCAP / v<=8) or a list (v9).

    Raises:
        ValueError: Not a list of profile mappings with every rosbag2 key.

    """
    from rosbags.rosbag2.metadata import parse_qos

    if isinstance(value, str):
        return _qos_from_string(value) if value.strip() else ()
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
        raise ValueError(f'offered_qos_profiles is not a list of mappings: {value!r}')
    try:
        return tuple(parse_qos(value))
    except (KeyError, TypeError) as exc:
        raise ValueError(f'offered QoS profile lacks {exc}') from exc

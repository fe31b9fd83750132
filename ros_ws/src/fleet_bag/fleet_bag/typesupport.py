"""Message definitions and type hashes from rosbags' Jazzy type store (no rclpy needed)."""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore


@lru_cache(maxsize=1)
def jazzy_typestore() -> Typestore:
    """The rosbags type store for ROS 2 Jazzy (common_interfaces, rosgraph_msgs, ...)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def message_definition(msgtype: str) -> tuple[str, str]:
    """Return ``(ros2msg definition text, RIHS01 type hash)`` for a Jazzy message type.

    The text has the layout rosbag2_storage_mcap writes into the MCAP schema: the root
    definition followed, for each dependency, by a line of 80 ``=``, a ``MSG: pkg/Name``
    line and that dependency's definition.

    Raises:
        KeyError: The type is unknown to the Jazzy type store.

    """
    store = jazzy_typestore()
    if msgtype not in store.fielddefs:
        raise KeyError(msgtype)
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)

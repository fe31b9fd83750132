"""fleet_bag: rosbag2 (Jazzy, MCAP) recording and fast reading, pure Python (no rclpy)."""

from .errors import BagContentError, BagCorruptError, BagError, BagNotFoundError, BagWriteError
from .merge import Collection, PartSummary, collect_parts, merge_bags
from .qos import QosSpec
from .reader import Bag, McapFileInfo, TopicInfo, open_bag
from .writer import BagWriter

__all__ = [
    'Bag',
    'BagContentError',
    'BagCorruptError',
    'BagError',
    'BagNotFoundError',
    'BagWriteError',
    'BagWriter',
    'Collection',
    'McapFileInfo',
    'PartSummary',
    'QosSpec',
    'TopicInfo',
    'collect_parts',
    'merge_bags',
    'open_bag',
]

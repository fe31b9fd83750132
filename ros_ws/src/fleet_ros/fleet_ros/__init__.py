"""fleet_ros: the thin rclpy layer shared by the nodes of the fleet.

``fleet_ros.topics`` is pure Python (no rclpy import), so offline tools such
as the bag checker use the same topic names and types as the nodes.
"""

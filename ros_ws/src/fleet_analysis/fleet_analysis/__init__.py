"""Offline analysis of fleet runs from their bags: time series, invariant checks, figures, report. No rclpy."""

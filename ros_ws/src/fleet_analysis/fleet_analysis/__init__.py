"""Offline analysis of fleet runs from their bags, no rclpy: time series, the check (figures of merit and
invariants, one verdict), figures, the report, and studies with the paper's claims table."""

"""Sense: the IMU sample of each attitude tick and its health (failed reads, stuck data, non-finite data)."""

"""Setpoint sources: built-in missions, mission files, the ground station, the failsafe landing."""

"""The command line and the tools around the flight: bench, selftest, install, ESC calibration, plots."""

"""Supervise: pre-arm checks, the failsafe state machine and the actions it takes."""

"""Inputs and records off the I2C bus: mocap poses over UDP, the flight log."""

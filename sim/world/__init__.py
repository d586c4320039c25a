"""The simulated world: plant, emulated I2C bus and chips, mocap emitter, disturbances, faults, lockstep clock."""

"""The runtime shell: the scheduler, the clocks, real-time set-up, sd_notify, the vehicle that wires the stages."""

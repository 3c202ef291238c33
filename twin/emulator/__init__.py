"""The emulated robot cell: the controller's firmware model and a pybullet plant behind a
real pseudo terminal, speaking only the serial protocol (its own process: `armtwin emulate`)."""

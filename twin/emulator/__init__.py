"""The emulated robot cell: the controller (its Python model, or the firmware itself on a
simulated ATmega2560) and a pybullet plant behind a real pseudo terminal, speaking only the
serial protocol (its own process: `armtwin emulate`)."""

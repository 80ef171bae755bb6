"""servotwin tuner: design math (pure), CANopen master, commissioning, Zenoh service."""

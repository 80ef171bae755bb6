"""CANopen master and the commissioning workflow."""

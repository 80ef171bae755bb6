"""servotwin drive emulator: plants, digital servo loops, the sample stepper, CANopen node."""

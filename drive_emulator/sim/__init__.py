"""The sample stepper: plant + loop + recorder, advanced by explicit sample steps."""

"""The CANopen (CiA 301 / CiA 402) device around the servo loop."""

"""The sample stepper: plant + loop + recorder, advanced by explicit sample steps."""
from drive_emulator.sim.drive import CycleResult, DriveConfig, ServoDrive
from drive_emulator.sim.recorder import Recorder, RecorderState

__all__ = ["CycleResult", "DriveConfig", "ServoDrive", "Recorder", "RecorderState"]

"""Continuous plants, discretised exactly (ZOH) at the loop rate."""
from drive_emulator.plants.discrete import (PLANT_NAMES, DiscretePlant, discretize_zoh,
                                            plant_from_json, plant_model)

__all__ = ["PLANT_NAMES", "DiscretePlant", "discretize_zoh", "plant_from_json",
           "plant_model"]

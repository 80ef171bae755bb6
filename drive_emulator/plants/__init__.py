"""Continuous plants, discretised exactly (ZOH) at the loop rate."""

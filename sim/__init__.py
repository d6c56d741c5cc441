"""Simulator: scenes, vehicle motion, radars, motion sensors and faults, all with ground truth."""

"""Simulated task suite: task specs, seeded scenes, stage detectors, evaluation."""

"""Perception: frames -> world point cloud for the policy."""

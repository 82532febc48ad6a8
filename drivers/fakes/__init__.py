"""Fakes at the hardware boundary (DESIGN §9): servers that the real vendor clients connect to."""

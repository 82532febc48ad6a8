"""Driver contract specs for the ur5 adapter on its fake hardware (see tests/test_driver_contract.py)."""

SPECS: list = []

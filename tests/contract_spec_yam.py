"""Driver contract specs for the yam adapter on its fake hardware (see tests/test_driver_contract.py)."""

SPECS: list = []

"""Driver contract specs for the flexiv adapter on its fake hardware (see tests/test_driver_contract.py)."""

SPECS: list = []

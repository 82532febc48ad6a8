"""Hardware-in-the-loop harness (``agrt hil``): scenarios run against one arm driver over the bus.

The harness talks to the driver only through the bus contract (docs/protocol.md): setpoints,
state, info, control, e-stop and liveliness. It starts the driver as a process
(``python -m drivers.<module>``) or attaches to a running one, so the same scenarios run
against the simulator, a driver on fake hardware, or a real arm. Usage: docs/hil.md.

Modules: :mod:`.client` (bus side), :mod:`.driverproc` (driver process), :mod:`.motion`
(plans), :mod:`.result` (checks and thresholds), :mod:`.scenarios` / :mod:`.faults` (the
scenarios), :mod:`.report` (JSON and table), :mod:`.plot` (PNG), :mod:`.runner` (the command).
"""

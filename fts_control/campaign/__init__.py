"""The fault campaign: faults injected into a running cell over real DDS, every output checked.

Rooms: :mod:`.relay` (the byte-patching relay between simulator and controller), :mod:`.monitor`
(every command checked; state, diagnostics, metrics kept), :mod:`.harness` (the rclpy node of
the campaign), :mod:`.processes` (the isolated environment, node processes, the cell),
:mod:`.checks` (a fault's result and the checks every fault shares), :mod:`.cases_inputs` and
:mod:`.cases_lifecycle` (the faults), :mod:`.run` (the campaign and its totals), :mod:`.report`
(the command line: ``python -m fts_control.fault_report``).
"""

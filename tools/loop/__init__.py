"""The closed loop in one process (compiled, no bus) and what it is measured against: the physical limit, the oracle
and the figures of merit.

May import: ``dbc``, ``dbc.base``, ``ecu`` and ``vehicle_sim``; no other ``tools`` subpackage.
"""

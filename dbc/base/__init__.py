"""What every absim package builds on: the one exception tree (``errors``), scenario files read into frozen
dataclasses with errors that name file and key (``scenario_file``), the one-source numba kernels (``jit``), and
the longitudinal slip that both sides compute (``slip``). The pure maths of ``ecu`` and ``vehicle_sim`` imports
this and nothing else of absim's platform.

May import: nothing of absim.
"""

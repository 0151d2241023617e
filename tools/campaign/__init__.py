"""`absim campaign`: sweeps and Monte Carlo campaigns of the compiled closed loop, and the Dask engine they (and
fleet replay, ``tools.replay.fleet``) run on.

May import: ``dbc``, ``dbc.base``, ``dbc.node``, ``ecu``, ``vehicle_sim`` and ``tools`` (the closed loop, the
scoreboard's figures of a run, the run's signal handling).
"""

"""``absim``: the command line. ``main`` dispatches, importing a subcommand's module only when it runs.

May import: everything of ``tools``, ``ecu``, ``vehicle_sim`` and ``dbc``, but ``main`` only lazily.
"""

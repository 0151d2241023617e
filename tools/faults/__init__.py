"""`absim faults`: the fault matrix, each fault of ``dbc.node.faults`` in a short run of its own."""

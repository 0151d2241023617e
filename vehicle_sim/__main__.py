"""``python -m vehicle_sim``: the simulator's process (as ``absim sim``)."""

import sys

from dbc.node.lean import node_process

node_process()  # before vehicle_sim.node brings python-can in: no asammdf in a node

from vehicle_sim.node import main  # noqa: E402

sys.exit(main())

"""``python -m vehicle_sim``: the simulator's process (as ``absim sim``)."""

from dbc.node.lean import node_process

node_process()  # before vehicle_sim.node brings python-can in: no asammdf in a node

from dbc.node.runtime import exit_now  # noqa: E402
from vehicle_sim.node import main  # noqa: E402

exit_now(main())  # no teardown: everything is written

"""``python -m ecu``: the ECU's process (as ``absim ecu``)."""

from dbc.node.lean import node_process

node_process()  # before ecu.node brings python-can in: no asammdf in a node

from dbc.node.runtime import exit_now  # noqa: E402
from ecu.node import main  # noqa: E402

exit_now(main())  # no teardown: everything is written

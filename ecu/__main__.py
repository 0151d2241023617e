"""``python -m ecu``: the ECU's process (as ``absim ecu``)."""

import sys

from dbc.node.lean import node_process

node_process()  # before ecu.node brings python-can in: no asammdf in a node

from ecu.node import main  # noqa: E402

sys.exit(main())

"""``absim sim`` and ``absim ecu``: one node on its own (``python -m vehicle_sim`` and ``python -m ecu`` too)."""

from __future__ import annotations

import argparse

from ecu import node as ecu_node
from vehicle_sim import node as sim_node


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "sim",
        help="the vehicle simulator node",
        description=sim_node.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sim_node.add_arguments(ap)
    ap.set_defaults(handler=sim_node.run)
    ap = sub.add_parser(
        "ecu", help="the ECU node", description=ecu_node.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ecu_node.add_arguments(ap)
    ap.set_defaults(handler=ecu_node.run)

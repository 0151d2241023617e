"""`absim run`: a braking run end to end, each node a process of its own on a real CAN bus, and what a run leaves: the
CAN log, the Rerun recording, the summary."""

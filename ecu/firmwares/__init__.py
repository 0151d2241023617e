"""The built-in firmwares (``ecu.interface.BUILTIN``): the paper's, the baselines it is compared with, and
absim's own."""

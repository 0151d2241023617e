"""The command line and the offline tools of absim: ``absim --help``."""

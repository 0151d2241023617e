"""``python -m dbc.node.recorder``: a node's recorder process (``dbc.node.recorder.process``)."""

from dbc.node.lean import node_process

if __name__ == "__main__":
    node_process(())  # before rerun's first archetype: pyarrow would import pandas for it
    from dbc.node.recorder.process import main
    from dbc.node.runtime import exit_now

    # no teardown of the Rerun SDK and pyarrow (most of a second): the files are finished, the marker written,
    # and the node waits for this process's end
    exit_now(main())

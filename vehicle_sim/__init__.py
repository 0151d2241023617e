"""The world: the quarter-car and its dynamic LuGre tyre (Patel, Edwards & Spurgeon 2007, section 2).

Nothing here is used by the firmware (``ecu``); the two sides share only the DBC contract.
"""

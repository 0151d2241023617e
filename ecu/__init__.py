"""The firmware: the sliding-mode observer and controller of Patel, Edwards & Spurgeon (2007).

The maths modules (model, slip_table, observer, controller, firmware, supervisor, interface, firmwares/) are
pure functions of state, measurement and calibration: no clock, no bus, no logging. The firmware carries its
own model and calibration (``calibration``); ``app`` is the tick with frames in and out, ``node`` the process.

May import: ``dbc`` (the maths only ``dbc.base`` and the contract, never ``dbc.node``). Never ``vehicle_sim``, ``tools``
or ``tests``.
"""

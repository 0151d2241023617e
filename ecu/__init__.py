"""The firmware: the sliding-mode observer and controller of Patel, Edwards & Spurgeon (2007).

The maths modules (model, slip_table, observer, controller, firmware) are pure functions of state,
measurement and calibration: no clock, no bus, no logging. The firmware carries its own model and
calibration (``calibration``) and never imports ``vehicle_sim``.
"""

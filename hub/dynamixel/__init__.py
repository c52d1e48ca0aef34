"""Dynamixel servos on dynamixel-sdk: MX-28 control tables, the servo bus, its errors.

``control_table`` holds the registers of both MX-28 firmwares as data; ``bus.ServoBus`` drives
real (or emulated) servos through the official SDK over ``port`` (the SDK's port handler and its
one-caller-at-a-time lock), configured by ``bus_config.BusConfig``; ``errors`` names what went
wrong.
"""

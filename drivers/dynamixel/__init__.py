"""Dynamixel Protocol 2.0: packets (``protocol``), X-series models and units (``models``), the bus (``bus``)."""

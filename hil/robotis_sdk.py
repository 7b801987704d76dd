"""The ROBOTIS ``dynamixel-sdk`` as an independent reference client, on any pyserial-like port object.

The SDK's ``PortHandler`` opens ``serial.Serial(port_name)`` itself, which cannot reach an in-memory
port; :func:`sdk_port` gives it an already-open port instead (a :class:`hil.dynamixel_chain.ChainPort`,
or a port that records the bytes the SDK sends). Imported only where the SDK is installed (tests,
``astroclimb bench bus``).
"""

from __future__ import annotations

from typing import Any


def sdk_available() -> bool:
    try:
        import dynamixel_sdk  # noqa: F401
    except ImportError:
        return False
    return True


def sdk_port(port: Any, baud_bps: int = 4_000_000) -> Any:
    """A ``dynamixel_sdk.PortHandler`` that talks to ``port`` (already open) at ``baud_bps``."""
    import dynamixel_sdk as sdk

    class _Handler(sdk.PortHandler):
        def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 (the SDK's name)
            self.ser = port
            self.is_open = True
            self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
            return True

        def closePort(self) -> None:  # noqa: N802
            self.is_open = False

    handler = _Handler(str(getattr(port, "port", "memory")))
    handler.baudrate = baud_bps
    handler.setupPort(baud_bps)
    return handler

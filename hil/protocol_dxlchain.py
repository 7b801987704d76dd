"""pyserial URL handler for ``dxlchain://NAME``: opens the in-memory chain registered under NAME.

pyserial finds this module through ``serial.protocol_handler_packages`` (``hil.dynamixel_chain.
register_chain`` adds ``hil`` to it), so the drivers open an emulated bus exactly like a real one.
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialBase, SerialException


class Serial(SerialBase):
    """A pyserial port whose far end is a registered :class:`hil.dynamixel_chain.DynamixelChain`."""

    def open(self) -> None:
        from hil.dynamixel_chain import CHAINS, ChainPort

        if self._port is None:
            raise SerialException("port must be configured before it can be used")
        if self.is_open:
            raise SerialException("port already open")
        name = str(self._port).split("://", 1)[1].strip("/")
        chain = CHAINS.get(name)
        if chain is None:
            raise SerialException(f"no emulated Dynamixel chain named {name!r} "
                                  f"(registered: {', '.join(sorted(CHAINS)) or 'none'})")
        self._inner = ChainPort(chain, str(self._port), self._baudrate)
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self, force_update: bool = False) -> None:
        pass

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        return self._inner.in_waiting

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        return self._inner.read(size)

    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        return self._inner.write(data)

    def reset_input_buffer(self) -> None:
        self._inner.reset_input_buffer()

    def reset_output_buffer(self) -> None:
        pass

    def flush(self) -> None:
        pass

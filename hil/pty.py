"""Pseudo-terminals as serial devices, with the wire's timing: the emulators' side of a "real" port.

A :class:`PtyPair` is an ``os.openpty()`` pair in raw mode; a driver opens :attr:`PtyPair.path`
(``/dev/pts/N``) exactly like ``/dev/ttyUSB0``. A pty moves bytes instantly, so each
:class:`WireDevice` keeps its own line: the host's bytes occupy it for 10 bits per byte at the baud
rate, then the device waits its return delay, then its reply occupies the line, and the reply is only
handed to the host once its last byte would have arrived. Bus budgets measured through it are real.

:class:`DeviceLoop` serves any number of devices (and pollers, e.g. a CAN responder) from one thread,
so what the devices see happens in one order: the order the host sent it.

A device can be unplugged and plugged back (:meth:`WireDevice.unplug`, :meth:`WireDevice.replug`), as a
USB adapter is pulled: its pty closes (the host's open port then fails every read and write with EIO)
and a new one takes its place. Give it a stable path first (:meth:`WireDevice.link_at`: a symlink to the
current pty, removed while unplugged, so opening it fails as opening a pulled ``/dev/ttyUSB0`` does) and
the host finds it again at the same path.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Callable

from controller.backend import BackendError

BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop


class HilError(BackendError):
    """The HIL rig could not be built or run (a pty, an emulator, a fault specification)."""


def wire_s(n_bytes: int, baud_bps: int) -> float:
    """Time ``n_bytes`` take on a UART line at ``baud_bps`` (8N1)."""
    return n_bytes * BITS_PER_BYTE / baud_bps


class PtyPair:
    """One pseudo-terminal: the master end stays here, the slave path is the device a driver opens."""

    def __init__(self) -> None:
        try:
            self.master_fd, self.slave_fd = os.openpty()
        except OSError as exc:
            raise HilError(f"hil: cannot open a pseudo-terminal ({exc})") from exc
        for fd in (self.master_fd, self.slave_fd):
            tty.setraw(fd, termios.TCSANOW)  # no echo, no line editing, no CR/LF translation
        os.set_blocking(self.master_fd, False)
        self.path = os.ttyname(self.slave_fd)  # kept open here: the master never sees EIO between opens

    def write(self, data: bytes) -> None:
        """Hand bytes to the host (all of them; the pty buffer drains as the host reads)."""
        view = memoryview(data)
        while view and self.master_fd >= 0:
            try:
                n = os.write(self.master_fd, view)
            except BlockingIOError:
                select.select([], [self.master_fd], [], 0.01)
                continue
            except OSError as exc:
                if exc.errno in (errno.EBADF, errno.EIO):
                    return  # closed under us (unplugged): the bytes go nowhere, as on a pulled cable
                raise
            view = view[n:]

    def read(self) -> bytes:
        if self.master_fd < 0:
            return b""
        try:
            return os.read(self.master_fd, 65536)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master_fd = self.slave_fd = -1


@dataclass
class WireStats:
    """What crossed one emulated line."""

    rx_bytes: int = 0  # host -> device
    tx_bytes: int = 0  # device -> host
    replies: int = 0
    busy_s: float = 0.0  # wire time of both directions


class WireDevice:
    """A device on one UART line: subclasses turn host bytes into replies (:meth:`respond`).

    ``respond(data)`` returns ``(reply_bytes, turnaround_s)``: the bytes to send and the device's own
    delay before sending them (the servos' return delays); the line's timing is added here.
    """

    def __init__(self, name: str, baud_bps: int, latency_s: float = 0.0) -> None:
        self.name = name
        self.baud_bps = int(baud_bps)
        self.latency_s = float(latency_s)  # a USB adapter's latency timer on the host side (0: none)
        self.pty: PtyPair | None = PtyPair()
        self.stats = WireStats()
        self._line_free_s = 0.0
        self.outbox: list[tuple[float, bytes]] = []
        self.link: str | None = None  # a stable path (symlink) to the current pty, if given one
        self.unplugs = 0

    @property
    def path(self) -> str:
        """Where the host opens this device: the stable link if it has one, else the pty's own path."""
        if self.link is not None:
            return self.link
        if self.pty is None:
            raise HilError(f"hil: {self.name} is unplugged and has no stable path")
        return self.pty.path

    @property
    def plugged(self) -> bool:
        return self.pty is not None

    @property
    def fd(self) -> int | None:
        """The master end the device loop watches (None while unplugged or closed)."""
        return self.pty.master_fd if self.pty is not None and self.pty.master_fd >= 0 else None

    def link_at(self, path: str) -> str:
        """Give the device a stable path: a symlink at ``path`` to its current pty (kept pointing at the
        pty across :meth:`replug`). Returns ``path``."""
        self.link = path
        if self.pty is not None:
            _point(path, self.pty.path)
        return path

    def unplug(self) -> None:
        """Pull the cable: the pty closes (the host's open port reads and writes EIO), the stable link goes
        (opening it fails: no such file), and nothing in flight reaches the host."""
        if self.pty is None:
            return
        if self.link is not None:
            try:
                os.unlink(self.link)
            except FileNotFoundError:
                pass
        self.pty.close()
        self.pty = None
        self.outbox = []
        self._line_free_s = 0.0
        self.unplugs += 1

    def replug(self) -> None:
        """Plug it back: a new pty, the stable link pointing at it (the host reopens the same path)."""
        if self.pty is not None:
            return
        self.pty = PtyPair()
        if self.link is not None:
            _point(self.link, self.pty.path)

    def respond(self, data: bytes) -> tuple[bytes, float]:  # pragma: no cover - every device overrides
        raise NotImplementedError

    def feed(self, data: bytes, t_s: float) -> None:
        """Host bytes arrived at ``t_s`` (the device loop's clock): answer them on the emulated line's schedule."""
        start = max(self._line_free_s, t_s)
        host_end = start + wire_s(len(data), self.baud_bps)
        self.stats.rx_bytes += len(data)
        reply, turnaround_s = self.respond(data)
        end = host_end
        if self.pty is None:
            return  # unplugged while it answered (a fault the answer itself set off): the answer is lost
        if reply:
            end = host_end + turnaround_s + wire_s(len(reply), self.baud_bps)
            self.outbox.append((end + self.latency_s, reply))
            self.stats.tx_bytes += len(reply)
            self.stats.replies += 1
        self.stats.busy_s += (end - host_end) + (host_end - start)
        self._line_free_s = end

    def close(self) -> None:
        if self.pty is not None:
            self.pty.close()
        if self.link is not None:
            try:
                os.unlink(self.link)
            except FileNotFoundError:
                pass


def _point(link: str, target: str) -> None:
    """Make ``link`` a symlink to ``target``, replacing what was there in one step."""
    tmp = f"{link}.{os.getpid()}.tmp"
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
    os.symlink(target, tmp)
    os.replace(tmp, link)


@dataclass
class DeviceLoop:
    """One thread serving every emulated device: reads host bytes, schedules and delivers replies.

    ``pollers`` run every iteration (at least every ``poll_s``), e.g. a CAN responder's ``poll(0)``.
    Replies are delivered at their due time: sleeping until ``spin_s`` before it, then spinning.
    ``clock`` (seconds) is what host bytes are stamped with and replies fall due on: the wall clock
    for a host; a clock moved by hand shows the wire's schedule without depending on how busy the
    machine is (a reply never reaches the host before that clock says its last byte arrived).
    """

    devices: list[WireDevice] = field(default_factory=list)
    pollers: list[Callable[[], None]] = field(default_factory=list)
    poll_s: float = 0.002
    spin_s: float = 1e-4
    on_error: Callable[[BaseException], None] | None = None
    clock: Callable[[], float] = time.perf_counter

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lock = threading.RLock()  # held while devices work: others may touch them under it
        self.error: BaseException | None = None

    def start(self) -> "DeviceLoop":
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="hil-devices", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        clock = self.clock
        try:
            while not self._stop.is_set():
                by_fd = {d.fd: d for d in self.devices if d.fd is not None}  # a device may be (un)plugged
                now = clock()
                due = min((t for d in self.devices for t, _ in d.outbox), default=None)
                wait = self.poll_s if due is None else min(self.poll_s, max(0.0, due - now - self.spin_s))
                try:
                    ready, _, _ = select.select(list(by_fd), [], [], wait)
                except OSError as exc:  # a pty closed by another thread between the map and the select
                    if exc.errno != errno.EBADF:
                        raise
                    continue
                with self.lock:
                    for fd in ready:
                        d = by_fd[fd]
                        if d.fd != fd:
                            continue  # unplugged (or replugged) since the select
                        data = d.pty.read() if d.pty is not None else b""
                        if data:
                            d.feed(data, clock())
                    for poll in self.pollers:
                        poll()
                    self._deliver(clock)
        except BaseException as exc:  # a crashed emulator must be visible, not a silent bus
            self.error = exc
            if self.on_error is not None:
                self.on_error(exc)

    def _deliver(self, clock: Callable[[], float]) -> None:
        for d in self.devices:
            if not d.outbox:
                continue
            if d.pty is None:
                d.outbox = []
                continue
            keep = []
            for due, data in d.outbox:
                left = due - clock()
                if left > self.spin_s:
                    keep.append((due, data))
                    continue
                while clock() < due:
                    pass
                if d.pty is not None:
                    d.pty.write(data)
            d.outbox = keep

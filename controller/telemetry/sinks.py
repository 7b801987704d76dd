"""Where telemetry goes: a file, an in-process gRPC server (optionally with the web viewer), a remote
viewer, or a spawned desktop viewer.

Every failure here (no viewer, no display, refused connection, port in use, unwritable path) becomes a
warning and an inactive sink, never an exception into the run. Nothing is logged to a recording before
its sink is open: rerun keeps data logged without a sink in memory, without bound.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote, urlparse

from controller.errors import AstroclimbError

MODES: tuple[str, ...] = ("off", "save", "serve", "web", "connect", "spawn")
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
DEFAULT_BIND = "127.0.0.1"


class TelemetryError(AstroclimbError):
    """A telemetry request is malformed (unknown mode, missing path or URL)."""


@dataclass(frozen=True)
class SinkSpec:
    """What the user asked for (``--rerun MODE`` and its options)."""

    mode: str = "off"
    path: Path | None = None  # save: the .rrd file
    url: str | None = None  # connect: e.g. rerun+http://127.0.0.1:9876/proxy
    bind_ip: str = DEFAULT_BIND  # serve / web: the gRPC server's address
    grpc_port: int = DEFAULT_GRPC_PORT
    web_port: int = DEFAULT_WEB_PORT
    server_memory_limit: str = "256MiB"  # the in-process server drops its oldest data beyond this

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise TelemetryError(f"--rerun: unknown mode {self.mode!r}; choose one of {', '.join(MODES)}")
        if self.mode == "save" and self.path is None:
            raise TelemetryError("--rerun save needs --rerun-path PATH.rrd")
        if self.mode == "connect" and not self.url:
            raise TelemetryError("--rerun connect needs --rerun-url URL (e.g. rerun+http://127.0.0.1:9876/proxy)")
        if not (0 <= self.grpc_port <= 65535 and 0 <= self.web_port <= 65535):
            raise TelemetryError(f"ports must be 0..65535, got grpc {self.grpc_port}, web {self.web_port}")

    @property
    def blocking(self) -> bool:
        """True for sinks that may wait on the network or a process (opened in the telemetry thread)."""
        return self.mode in ("connect", "spawn")


@dataclass
class SinkStatus:
    """The outcome of opening a sink: active or not, what to tell the user."""

    active: bool = False
    url: str | None = None  # where a viewer connects (serve / web / connect)
    web_url: str | None = None
    messages: list[str] = field(default_factory=list)  # information for the operator
    warnings: list[str] = field(default_factory=list)


def grpc_url(host: str, port: int) -> str:
    """The URL a Rerun viewer connects to for an in-process server at host:port."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return f"rerun+http://{shown}:{port}/proxy"


def port_free(host: str, port: int) -> bool:
    """True if a TCP server could bind host:port now."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # as the servers bind (tokio sets SO_REUSEADDR): a port whose last connections linger in
        # TIME_WAIT after a run is free to them, and must be to this probe
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def endpoint_of(url: str) -> tuple[str, int]:
    """(host, port) of a rerun+http / http URL; raises TelemetryError if there is none."""
    parsed = urlparse(url)
    if not parsed.hostname:
        raise TelemetryError(f"--rerun-url {url!r}: expected rerun+http://HOST:PORT/proxy")
    return parsed.hostname, parsed.port or DEFAULT_GRPC_PORT


def listening(host: str, port: int, timeout_s: float = 0.5) -> bool:
    """True if something accepts TCP connections at host:port (a quick probe, bounded by timeout_s)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def display_available() -> bool:
    """A desktop viewer can only open a window where a display exists."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_sink(rec: "object", spec: SinkSpec) -> SinkStatus:
    """Attach the sink ``spec`` asks for to the recording ``rec``; never raises for an unavailable sink."""
    import rerun as rr

    st = SinkStatus()
    try:
        if spec.mode == "off":
            return st
        if spec.mode == "save":
            path = Path(spec.path)  # type: ignore[arg-type]
            path.parent.mkdir(parents=True, exist_ok=True)
            rec.set_sinks(rr.FileSink(str(path)))  # type: ignore[attr-defined]
            st.active = True
            st.messages.append(f"rerun: recording to {path}")
            return st
        if spec.mode in ("serve", "web"):
            if not port_free(spec.bind_ip, spec.grpc_port):
                st.warnings.append(f"rerun: cannot serve on {spec.bind_ip}:{spec.grpc_port} (address in use or "
                                   "not available); telemetry off")
                return st
            rec.set_sinks(rr.GrpcServerSink(bind_ip=spec.bind_ip, port=spec.grpc_port,  # type: ignore[attr-defined]
                                            server_memory_limit=spec.server_memory_limit))
            st.active = True
            st.url = grpc_url(spec.bind_ip, spec.grpc_port)
            where = "this machine only" if spec.bind_ip.startswith("127.") or spec.bind_ip == "::1" \
                else f"every host that can reach {spec.bind_ip}"
            st.messages.append(f"rerun: serving on {spec.bind_ip}:{spec.grpc_port} ({where}); "
                               f"connect a viewer with: rerun --connect {st.url}")
            if spec.mode == "web":
                if not port_free("0.0.0.0", spec.web_port):
                    st.warnings.append(f"rerun: web viewer port {spec.web_port} is in use; web viewer not started "
                                       f"(the gRPC server still runs at {st.url})")
                    return st
                rr.serve_web_viewer(web_port=spec.web_port, open_browser=False, connect_to=st.url)
                st.web_url = f"http://127.0.0.1:{spec.web_port}/?url={quote(st.url, safe='')}"
                st.warnings.append(
                    f"rerun: the web viewer listens on ALL interfaces (0.0.0.0:{spec.web_port}); anyone who can "
                    f"reach this machine can load the viewer page. Open {st.web_url}")
                if spec.bind_ip.startswith("127."):
                    st.messages.append(
                        f"rerun: the page fetches data from {st.url}, which only this machine reaches; from another "
                        f"machine tunnel both ports (ssh -L {spec.web_port}:127.0.0.1:{spec.web_port} "
                        f"-L {spec.grpc_port}:127.0.0.1:{spec.grpc_port} ROBOT) or pass --rerun-bind ADDR")
            return st
        if spec.mode == "connect":
            host, port = endpoint_of(spec.url or "")
            if not listening(host, port):
                st.warnings.append(f"rerun: no viewer answers at {spec.url}; telemetry off for this run")
                return st
            rec.connect_grpc(spec.url)  # type: ignore[attr-defined]
            st.active = True
            st.url = spec.url
            st.messages.append(f"rerun: streaming to {spec.url}")
            return st
        if spec.mode == "spawn":
            if shutil.which("rerun") is None:
                st.warnings.append("rerun: no `rerun` viewer executable on PATH; telemetry off "
                                   "(use --rerun serve and connect a viewer from elsewhere)")
                return st
            if not display_available():
                st.warnings.append("rerun: no display (DISPLAY / WAYLAND_DISPLAY unset) for a desktop viewer; "
                                   "telemetry off (use --rerun serve or --rerun web)")
                return st
            if not port_free("127.0.0.1", spec.grpc_port) and not listening("127.0.0.1", spec.grpc_port):
                st.warnings.append(f"rerun: port {spec.grpc_port} unusable for a viewer; telemetry off")
                return st
            rec.spawn(port=spec.grpc_port, connect=True, memory_limit="25%")  # type: ignore[attr-defined]
            st.active = True
            st.url = grpc_url("127.0.0.1", spec.grpc_port)
            st.messages.append("rerun: spawned the desktop viewer")
            return st
    except TelemetryError as exc:
        st.active = False
        st.warnings.append(str(exc))
    except Exception as exc:  # rerun raises plain RuntimeError / OSError for unavailable sinks
        st.active = False
        st.warnings.append(f"rerun: --rerun {spec.mode} failed ({type(exc).__name__}: {exc}); telemetry off")
    return st

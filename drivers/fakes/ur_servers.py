"""Small TCP servers of the fake UR controller: a threaded accept loop, the line-based
dashboard server (port 29999) and the URScript sink (ports 30002/30003).

Replies follow the texts UR's dashboard server documents (e.g. ``Robotmode: RUNNING``,
``Safetymode: PROTECTIVE_STOP``, ``Program running: true``); ur_rtde's DashboardClient parses
``PolyscopeVersion`` for ``d.d.d.d`` and ``is in remote control`` for ``true``/``false``.
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import TYPE_CHECKING, Callable

from agrt import timing

if TYPE_CHECKING:
    from drivers.fakes.ur_controller import FakeURController

log = logging.getLogger("drivers.fakes.ur")


class TcpServer:
    """Listen on (host, port); ``handler(sock)`` runs in one thread per client."""

    def __init__(self, host: str, port: int, handler: Callable[[socket.socket], None], name: str):
        self.name, self._handler = name, handler
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind((host, port))  # OSError (in use, bad address) reaches the caller
        self._lsock.listen(8)
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._accept, name=f"fake-ur-{name}", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                sock, _ = self._lsock.accept()
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(sock)
            threading.Thread(target=self._serve, args=(sock,), name=f"fake-ur-{self.name}-client",
                             daemon=True).start()

    def _serve(self, sock: socket.socket) -> None:
        try:
            self._handler(sock)
        except OSError:
            pass  # the client or close() dropped the connection
        except Exception:
            log.exception("fake UR %s: client handler failed", self.name)
        finally:
            with self._lock:
                if sock in self._clients:
                    self._clients.remove(sock)
            sock.close()

    def close(self) -> None:
        self._closed = True
        try:
            self._lsock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._lsock.close()
        with self._lock:
            clients, self._clients = self._clients, []
        for s in clients:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._thread.join(1.0)


def read_lines(sock: socket.socket):
    """Yield decoded lines (without the newline) until the peer closes."""
    buf = b""
    while True:
        chunk = sock.recv(4096)
        if not chunk:
            return
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            yield line.decode("utf-8", errors="replace").strip()


def dashboard_handler(ctrl: "FakeURController") -> Callable[[socket.socket], None]:
    def handle(sock: socket.socket) -> None:
        sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
        for line in read_lines(sock):
            reply = ctrl.dashboard(line)
            sock.sendall((reply + "\n").encode())
            if line == "quit":
                return
    return handle


def script_handler(ctrl: "FakeURController", quiet_s: float = 0.05) -> Callable[[socket.socket], None]:
    """Bytes after a pause of ``quiet_s`` start a new script (ur_rtde keeps the socket open)."""
    def handle(sock: socket.socket) -> None:
        t_last = 0.0
        while True:
            chunk = sock.recv(65536)
            if not chunk:
                return
            t = timing.wall_monotonic_s()
            ctrl.script_bytes(chunk, new_script=t - t_last > quiet_s)
            t_last = t
    return handle

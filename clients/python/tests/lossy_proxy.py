"""A TCP proxy in front of the server that can lose responses for real.

It relays bytes both ways. While armed (:meth:`LossyProxy.lose_next`), it watches the server's
HTTP/2 frames: every frame passes except the first HEADERS frame of a stream, the head of a
response, which is dropped together with the connection. The
server has then answered, so it has committed the request's charge ("durable before delivery"),
but the client only sees its connection break, as after a network fault.
"""

from __future__ import annotations

import socket
import threading

_FRAME_HEADER = 9
_HEADERS = 0x1


def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("closed")
        buf += chunk
    return bytes(buf)


class LossyProxy:
    """Listens on 127.0.0.1 (``address``) and forwards each connection to ``upstream``."""

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.address = "127.0.0.1:%d" % self._listener.getsockname()[1]
        self._lock = threading.Lock()
        self._to_lose = 0
        #: Responses dropped so far.
        self.lost = 0
        #: Connections accepted so far.
        self.connections = 0
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    def lose_next(self, n: int = 1) -> None:
        """Drops the next ``n`` responses, each with its connection."""
        with self._lock:
            self._to_lose = n

    def close(self) -> None:
        self._closed = True
        self._listener.close()

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            with self._lock:
                self.connections += 1
            server = socket.create_connection(self.upstream)
            threading.Thread(target=self._up, args=(client, server), daemon=True).start()
            threading.Thread(target=self._down, args=(server, client), daemon=True).start()

    @staticmethod
    def _cut(*socks: socket.socket) -> None:
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def _up(self, client: socket.socket, server: socket.socket) -> None:
        try:
            while chunk := client.recv(65536):
                server.sendall(chunk)
        except OSError:
            pass
        self._cut(client, server)

    def _down(self, server: socket.socket, client: socket.socket) -> None:
        try:
            while True:
                header = _read_exact(server, _FRAME_HEADER)
                length = int.from_bytes(header[:3], "big")
                kind = header[3]
                stream = int.from_bytes(header[5:9], "big") & 0x7FFF_FFFF
                payload = _read_exact(server, length)
                if kind == _HEADERS and stream != 0:
                    with self._lock:
                        lose = self._to_lose > 0
                        if lose:
                            self._to_lose -= 1
                            self.lost += 1
                    if lose:
                        break
                client.sendall(header + payload)
        except (OSError, ConnectionError):
            pass
        self._cut(client, server)

"""A token in front of the console when it is reachable beyond this machine.

viser has no access control, and the console drives a robot (Start, Stop, relabel), so
bound beyond loopback it sits behind this small proxy: viser listens on 127.0.0.1, the proxy
on the public address. A request that carries `?token=...` (the URL printed at start, as
notebook servers do) is answered with a cookie and a redirect to the same page without it;
every later request - the page's assets and its websocket - must carry that cookie. Others
are refused with 403 and logged.
"""

from __future__ import annotations

import asyncio
import hmac
import secrets
import socket
import threading
from collections.abc import Callable
from urllib.parse import parse_qsl, urlencode, urlsplit

COOKIE = "symrl_console_token"


class ConsoleError(Exception):
    """The console could not start; the message says what to change."""


MAX_HEAD = 16384


def new_token() -> str:
    return secrets.token_urlsafe(18)


def is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def free_port(host: str, start: int) -> int:
    """The first port from `start` on that `host` can bind (viser's own rule for a busy one)."""
    for port in range(start, min(start + 100, 65536)):
        with socket.socket() as s:
            try:
                s.bind((host, port))
                return port
            except OSError:
                continue
    raise OSError(f"no free port in {start}-{start + 99} on {host}")


class TokenGate:
    def __init__(
        self, host: str, port: int, upstream_port: int, token: str, log: Callable[[str], None]
    ) -> None:
        self.host, self.port, self.upstream_port = host, port, upstream_port
        self.token, self.log = token, log
        self.refused = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="console-token", daemon=True)
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise self._error

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(
                asyncio.start_server(self._client, self.host, self.port)
            )
        except BaseException as exc:  # the port is taken, the address is not ours
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()

    def close(self) -> None:
        def stop() -> None:
            self._server.close()
            self._loop.stop()

        if self._error is None:
            self._loop.call_soon_threadsafe(stop)
            self._thread.join(5)

    # -- one connection ---------------------------------------------------------------------------
    def _authorised(self, head: bytes) -> tuple[bool, str | None]:
        """(cookie ok, where to redirect when the URL carries the right token)."""
        lines = head.decode("latin-1").split("\r\n")
        try:
            _, target, _ = lines[0].split(" ", 2)
        except ValueError:
            return False, None
        cookies = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            if name.strip().lower() == "cookie":
                for part in value.split(";"):
                    k, _, v = part.strip().partition("=")
                    cookies[k] = v
        if hmac.compare_digest(cookies.get(COOKIE, ""), self.token):
            return True, None
        url = urlsplit(target)
        query = parse_qsl(url.query, keep_blank_values=True)
        given = dict(query).get("token", "")
        if given and hmac.compare_digest(given, self.token):
            rest = urlencode([(k, v) for k, v in query if k != "token"])
            return False, (url.path or "/") + (f"?{rest}" if rest else "")
        return False, None

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        try:
            head = await reader.readuntil(b"\r\n\r\n")
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ConnectionError):
            writer.close()
            return
        if len(head) > MAX_HEAD:
            writer.close()
            return
        ok, redirect = self._authorised(head)
        if redirect is not None:
            writer.write(
                (
                    f"HTTP/1.1 302 Found\r\nLocation: {redirect}\r\nSet-Cookie: "
                    f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict\r\n"
                    "Content-Length: 0\r\nConnection: close\r\n\r\n"
                ).encode()
            )
            await writer.drain()
            writer.close()
            return
        if not ok:
            self.refused += 1
            self.log(
                f"console: refused a connection from {peer[0] if peer else '?'} (no valid token)"
            )
            body = b"symrl-robot console: open the URL with its token, as printed at start\n"
            writer.write(
                b"HTTP/1.1 403 Forbidden\r\nContent-Type: text/plain\r\n"
                b"Content-Length: " + str(len(body)).encode() + b"\r\n"
                b"Connection: close\r\n\r\n" + body
            )
            await writer.drain()
            writer.close()
            return
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        except OSError:
            writer.close()
            return
        up_writer.write(head)
        await asyncio.gather(_pipe(reader, up_writer), _pipe(up_reader, writer))


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while chunk := await reader.read(65536):
            writer.write(chunk)
            await writer.drain()
    except (ConnectionError, asyncio.CancelledError):
        pass
    finally:
        try:
            writer.close()
        except Exception:
            pass

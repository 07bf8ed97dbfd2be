"""uvicorn's httptools protocol with the limits uvicorn does not have.

uvicorn bounds idle keep-alive connections (``timeout_keep_alive``) but cancels that timer on the
first byte of the next request and arms nothing on a fresh connection, does not bound header size
under httptools, and waits for a declared body for ever. So a client that trickles its headers a
byte at a time, or declares a body and never sends it, holds a connection (and, with the body, a
request slot) indefinitely. This subclass adds, per connection:

- ``header_timeout_s``: from the moment the connection opens or the previous response completes,
  the next request's whole header block must arrive within this time, else the connection is
  closed (a trickling client is dropped; an idle keep-alive one is closed by uvicorn's own, shorter
  ``timeout_keep_alive`` first);
- ``max_header_bytes``: request line + header names and values over this -> ``431`` and close;
- ``body_timeout_s``: from the end of the headers, the declared body must arrive within this time,
  else ``408`` and close (the app's pending ``receive`` sees a disconnect).

``make_protocol(...)`` returns a subclass carrying the values; ``sncm-serve`` passes it to uvicorn as
its ``http`` implementation.
"""

from __future__ import annotations

from asyncio import TimerHandle

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


class HeadersTooLarge(Exception):
    """Raised inside a parser callback; httptools turns it into an HttpParserCallbackError."""


def _plain(status: bytes, msg: str) -> bytes:
    body = msg.encode()
    return (
        b"HTTP/1.1 " + status + b"\r\ncontent-type: application/json\r\n"
        b"content-length: " + str(len(body)).encode() + b"\r\nconnection: close\r\n\r\n" + body
    )


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0
    max_header_bytes: int = 16 * 1024

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self._guard: TimerHandle | None = None
        self._header_bytes = 0
        self._too_large = False
        super().connection_made(transport)
        self._arm(self.header_timeout_s, None)

    # -- timers ----------------------------------------------------------------------------------
    def _arm(self, seconds: float, response: bytes | None) -> None:
        self._disarm()
        self._guard = self.loop.call_later(seconds, self._expire, response)

    def _disarm(self) -> None:
        if self._guard is not None:
            self._guard.cancel()
            self._guard = None

    def _expire(self, response: bytes | None) -> None:
        self._guard = None
        if self.transport.is_closing():
            return
        if response is not None and (self.cycle is None or not self.cycle.response_started):
            self.transport.write(response)
        self.transport.close()

    # -- parser callbacks ------------------------------------------------------------------------
    def on_message_begin(self) -> None:
        self._header_bytes = 0
        super().on_message_begin()

    def on_url(self, url: bytes) -> None:
        self._count(len(url))
        super().on_url(url)

    def on_header(self, name: bytes, value: bytes) -> None:
        self._count(len(name) + len(value) + 4)
        super().on_header(name, value)

    def _count(self, n: int) -> None:
        self._header_bytes += n
        if self._header_bytes > self.max_header_bytes:
            self._too_large = True
            raise HeadersTooLarge

    def on_headers_complete(self) -> None:
        self._disarm()
        super().on_headers_complete()
        if self.cycle is not None and self.cycle.more_body:
            msg = f'{{"error": "the request body did not arrive within {self.body_timeout_s:g} s"}}'
            self._arm(self.body_timeout_s, _plain(b"408 Request Timeout", msg))

    def on_message_complete(self) -> None:
        self._disarm()
        super().on_message_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm(self.header_timeout_s, None)

    def send_400_response(self, msg: str) -> None:
        if self._too_large:  # our callback refused the headers: say so with the right status
            text = f'{{"error": "request headers are over {self.max_header_bytes} bytes"}}'
            self.transport.write(_plain(b"431 Request Header Fields Too Large", text))
            self.transport.close()
            return
        super().send_400_response(msg)

    def connection_lost(self, exc) -> None:
        self._disarm()
        super().connection_lost(exc)


def make_protocol(header_timeout_s: float, body_timeout_s: float, max_header_bytes: int) -> type:
    """A ``GuardedHttpToolsProtocol`` subclass with these limits (uvicorn instantiates it per connection)."""
    return type(
        "SNCMHttpProtocol",
        (GuardedHttpToolsProtocol,),
        {
            "header_timeout_s": header_timeout_s,
            "body_timeout_s": body_timeout_s,
            "max_header_bytes": max_header_bytes,
        },
    )

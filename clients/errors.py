"""The client's exceptions: one base to catch, httpx-style subclasses to tell cases apart.

ActClientError                 anything the client raises on purpose
├── ClientInputError           a frame, speed or command that is wrong before anything is sent
├── TransportError             no answer came back
│   ├── ConnectError           could not connect (retried ``retries`` times first)
│   └── RequestTimeoutError    connected, but the answer did not come in time (not retried)
├── HTTPStatusError            the server answered with a non-2xx status (never retried)
│   ├── RequestRejectedError   4xx: the request was wrong (``error`` names what)
│   └── ServerError            5xx: e.g. 503 queue full or no bundle yet (``retry_after_s``)
└── ResponseDecodingError      a 2xx answer that is not what the API promises
"""

from __future__ import annotations


class ActClientError(Exception):
    """Base of every error the sncm client raises."""


class ClientInputError(ActClientError, ValueError):
    """The caller's input is invalid; nothing was sent."""


class TransportError(ActClientError):
    """The request got no HTTP answer."""


class ConnectError(TransportError):
    """No connection could be made, after every retry."""


class RequestTimeoutError(TransportError):
    """The server did not answer within the timeout."""


class HTTPStatusError(ActClientError):
    """The server answered with an error status; ``error`` is its message, ``details`` its field list."""

    def __init__(
        self,
        message: str,
        *,
        status_code: int,
        error: str,
        details: list | None = None,
        retry_after_s: float | None = None,
    ) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.error = error
        self.details = details
        self.retry_after_s = retry_after_s


class RequestRejectedError(HTTPStatusError):
    """A 4xx answer: the request itself was wrong."""


class ServerError(HTTPStatusError):
    """A 5xx answer: the server could not serve it now (503) or failed."""


class ResponseDecodingError(ActClientError):
    """A 2xx answer whose body is not what the API promises."""


__all__ = [
    "ActClientError",
    "ClientInputError",
    "ConnectError",
    "HTTPStatusError",
    "RequestRejectedError",
    "RequestTimeoutError",
    "ResponseDecodingError",
    "ServerError",
    "TransportError",
]

"""Service-only errors, extending ``sncm.errors``: each carries its HTTP status (and headers).

The app maps every ``SNCMError`` to ``{"error": ...}`` in one table (``sncm.service.app``); these
are the cases only a server has: a full queue, a body over the limit, a missing token, no bundle.
"""

from __future__ import annotations

from sncm.errors import BundleError, InvalidInputError, SNCMError

__all__ = [
    "AdminDisabledError",
    "BundleError",
    "InvalidInputError",
    "ModelNotFoundError",
    "NotReadyError",
    "PayloadTooLargeError",
    "QueueFullError",
    "ReloadFailedError",
    "SNCMError",
    "ServiceError",
    "UnauthorizedError",
    "UnsupportedMediaTypeError",
    "ValidationFailedError",
]


class ServiceError(SNCMError):
    """Base of the errors only the service raises; ``headers`` go into the HTTP response."""

    status_code = 500
    headers: dict[str, str] = {}


class QueueFullError(ServiceError):
    """The micro-batcher's queue is full: come back later rather than pile up (503 + Retry-After)."""

    status_code = 503

    def __init__(self, message: str, *, retry_after_s: float) -> None:
        super().__init__(message)
        self.headers = {"Retry-After": str(max(1, round(retry_after_s)))}


class BatchTimeoutError(ServiceError):
    """The batch holding this request did not come back in time (503; the worker is reported unhealthy)."""

    status_code = 503
    headers = {"Retry-After": "1"}


class InferenceFailedError(ServiceError):
    """The runtime failed on a validated batch: a server fault, logged with its traceback, told plainly."""

    status_code = 500


class ForbiddenPathError(ServiceError):
    """/admin/reload was given a bundle outside the bundle root (403, without saying what exists)."""

    status_code = 403


class TooManyRequestsError(ServiceError):
    """More requests in flight than SNCM_MAX_CONCURRENT_REQUESTS (503 + Retry-After)."""

    status_code = 503
    headers = {"Retry-After": "1"}


class NotReadyError(ServiceError):
    """No bundle is loaded yet (startup, or the first load failed)."""

    status_code = 503
    headers = {"Retry-After": "1"}


class PayloadTooLargeError(ServiceError):
    """The request body is over ``SNCM_MAX_BODY_BYTES``."""

    status_code = 413


class UnsupportedMediaTypeError(ServiceError):
    """A ``Content-Type`` this endpoint does not take."""

    status_code = 415


class UnauthorizedError(ServiceError):
    """Missing or wrong bearer token on an admin endpoint (RFC 6750: 401 + WWW-Authenticate)."""

    status_code = 401

    def __init__(self, message: str, *, invalid_token: bool = False) -> None:
        super().__init__(message)
        challenge = 'Bearer realm="sncm-admin"'
        if invalid_token:
            challenge += ', error="invalid_token"'
        self.headers = {"WWW-Authenticate": challenge}


class AdminDisabledError(ServiceError):
    """Admin endpoints are off because no token is configured."""

    status_code = 403


class ModelNotFoundError(ServiceError):
    """An OIP request names a model or version this server does not serve."""

    status_code = 404


class ValidationFailedError(InvalidInputError):
    """A request body that does not fit its schema; ``details`` lists each field and what was wrong."""

    def __init__(self, message: str, details: list[dict]) -> None:
        super().__init__(message)
        self.details = details


class ReloadFailedError(ServiceError):
    """A reload whose bundle did not verify; the old bundle keeps serving."""

    status_code = 409

"""sncm.clients: the HTTP client, the driving agent, the closed-loop benchmark, the CARLA agent, the demo.

The public surface of the client is pinned here (``__all__``); the benchmark is ``sncm-bench``
(``sncm.evaluation.bench``), the CARLA agent ``sncm-carla`` and the demo ``sncm demo``.
"""

from sncm.clients.agent import Action, DrivingAgent, HttpPolicy, PostProcessConfig, ServedPolicy, post_process
from sncm.clients.client import ActClient, AsyncActClient, ClientConfig
from sncm.clients.errors import (
    ActClientError,
    ClientInputError,
    ConnectError,
    HTTPStatusError,
    RequestRejectedError,
    RequestTimeoutError,
    ResponseDecodingError,
    ServerError,
    TransportError,
)
from sncm.clients.wire import ActResult, InferResult

__all__ = [
    "Action",
    "ActClient",
    "ActClientError",
    "ActResult",
    "AsyncActClient",
    "ClientConfig",
    "ClientInputError",
    "ConnectError",
    "DrivingAgent",
    "HTTPStatusError",
    "HttpPolicy",
    "InferResult",
    "PostProcessConfig",
    "RequestRejectedError",
    "RequestTimeoutError",
    "ResponseDecodingError",
    "ServedPolicy",
    "ServerError",
    "TransportError",
    "post_process",
]

"""The driving agent against a running service: ``ServedPolicy`` behind ``POST /act`` (or gRPC
``ModelInfer``), post-processed by
``sncm.driving`` (CIL's rules, ``DrivingAgent``), which this module re-exports for the clients."""

from __future__ import annotations

import numpy as np

from sncm.clients.client import ActClient
from sncm.commands import Command
from sncm.driving import (  # noqa: F401 - the clients' names for them
    CIL_BRAKE_THRESHOLD,
    CIL_RESTART_TARGET,
    CIL_SHOULD_MOVE_ABOVE,
    CIL_SPEED_CAP,
    CIL_STOPPED_BELOW,
    Action,
    DrivingAgent,
    Policy,
    PostProcessConfig,
    post_process,
)


class ServedPolicy:
    """A policy behind ``POST /act`` of a running ``sncm-serve`` — or behind its gRPC ``ModelInfer``
    when ``client`` is a ``sncm.clients.grpc_client.GrpcActClient`` (the same ``act``)."""

    def __init__(self, client: ActClient) -> None:
        self.client = client
        self.model_version: str | None = None
        self.predicted_speed: float | None = None  # the last answer's speed-head prediction [m/s]

    @classmethod
    def connect(
        cls, url: str, *, binary: bool = True, agent_id: str | None = None, timeout: float = 30.0
    ) -> ServedPolicy:
        return cls(ActClient(url, binary=binary, agent_id=agent_id, timeout=timeout))

    def act(self, frame: np.ndarray, speed: float, command: Command) -> tuple[float, float, float]:
        r = self.client.act(frame, speed, command)
        self.model_version = r.model_version
        self.predicted_speed = r.predicted_speed
        return (r.steer, r.throttle, r.brake)

    def close(self) -> None:
        self.client.close()


HttpPolicy = ServedPolicy  # its name before the gRPC transport; kept for existing callers

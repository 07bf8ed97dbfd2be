"""Start ``sncm-serve`` as a subprocess on a free loopback port and stop it again.

The benchmark (``sncm-bench --bundle``) and the demo drive a policy through the real service, so
they launch the real command rather than an in-process app: what they measure is what a user
runs. The server's log goes to a file so a failure to start can be shown.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from sncm.clients.client import ActClient
from sncm.clients.errors import ActClientError, TransportError

START_TIMEOUT_S = 60.0  # [s] loading and verifying a bundle takes a few seconds on 2 cores
STOP_TIMEOUT_S = 10.0  # [s] after SIGTERM before SIGKILL


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def serve_command() -> list[str]:
    """``sncm-serve`` from this environment (the console script, else ``python -m``)."""
    exe = Path(sys.executable).with_name("sncm-serve")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("sncm-serve")
    return [found] if found else [sys.executable, "-m", "sncm.service.cli"]


class ServeProcess:
    """``with ServeProcess(bundle) as server: ActClient(server.url)...``; waits until ready."""

    def __init__(
        self,
        bundle: str | Path,
        *,
        log_path: str | Path | None = None,
        port: int | None = None,
        extra_args: tuple[str, ...] = (),
        env: dict[str, str] | None = None,
        grpc: bool = False,
    ) -> None:
        self.bundle = Path(bundle)
        self.host = "127.0.0.1"
        self.port = port or free_port(self.host)
        self.url = f"http://{self.host}:{self.port}"
        # grpc: also the Open Inference Protocol over gRPC (sncm-serve --grpc-port), on a free port
        self.grpc_port = free_port(self.host) if grpc else None
        self.grpc_target = f"{self.host}:{self.grpc_port}" if grpc else None
        self.log_path = Path(log_path) if log_path else None
        self.extra_args = tuple(extra_args)
        self.env = env
        self._proc: subprocess.Popen | None = None
        self._log = None

    def start(self, timeout_s: float = START_TIMEOUT_S) -> ServeProcess:
        cmd = [
            *serve_command(),
            "--bundle",
            str(self.bundle),
            "--host",
            self.host,
            "--port",
            str(self.port),
            "--log-level",
            "warning",
            *(["--grpc-port", str(self.grpc_port)] if self.grpc_port else []),
            *self.extra_args,
        ]
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"), **(self.env or {})}
        self._log = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL  # noqa: SIM115
        self._proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + timeout_s
        with ActClient(self.url, retries=0, timeout=5.0) as client:
            while True:
                if self._proc.poll() is not None:
                    raise RuntimeError(
                        f"sncm-serve exited with status {self._proc.returncode}{self._log_tail()}"
                    )
                try:
                    if client.ready():
                        return self
                except TransportError:
                    pass
                except ActClientError as exc:
                    self.stop()
                    raise RuntimeError(f"sncm-serve answered oddly while starting: {exc}") from None
                if time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(f"sncm-serve was not ready after {timeout_s:.0f} s{self._log_tail()}")
                time.sleep(0.1)

    def _log_tail(self) -> str:
        if self.log_path and self.log_path.exists():
            return "; its log ends:\n" + self.log_path.read_text(errors="replace")[-2000:]
        return ""

    def stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._log not in (None, subprocess.DEVNULL):
            self._log.close()
        self._log = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def __enter__(self) -> ServeProcess:
        return self.start() if self._proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

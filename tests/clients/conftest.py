"""Fixtures for the client tests: the real ``sncm-serve`` command on a loopback port over ``tiny_bundle``."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.clients.serve import ServeProcess


@pytest.fixture(scope="session")
def served(tiny_bundle, tmp_path_factory):
    """A running ``sncm-serve --bundle tiny_bundle`` (subprocess, started by ``ServeProcess``)."""
    log = tmp_path_factory.mktemp("serve") / "serve.log"
    # onnxruntime: the exact reference the client tests compare against (auto would pick OpenVINO bf16 here)
    with ServeProcess(
        tiny_bundle, log_path=log, extra_args=("--max-wait-ms", "0", "--backend", "onnxruntime")
    ) as server:
        yield server


@pytest.fixture
def frames():
    """Four random (88, 200, 3) RGB frames, fixed seed."""
    return np.random.default_rng(7).integers(0, 256, (4, 88, 200, 3), dtype=np.uint8)

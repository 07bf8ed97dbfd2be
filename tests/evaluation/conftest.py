"""Fixtures for the evaluation tests (sncm-bench, the junction test, the protocol, the harness)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def in_process(tiny_bundle):
    """The tiny bundle run directly in this process (the one bundle runner, onnxruntime)."""
    from sncm.runtime import BundleRunner

    return BundleRunner.load(tiny_bundle)

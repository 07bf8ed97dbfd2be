"""sncm.service: the FastAPI + onnxruntime policy server (``sncm-serve``). Never imports torch.

``create_app(settings, policy, registry)`` builds the app; ``BundleRunner.load`` (``sncm.runtime``) verifies and opens a
bundle; ``DataPlane`` is the transport-independent handler; ``METRIC_NAMES`` lists every metric.
"""

from sncm.runtime import BundleRunner, RuntimeOptions
from sncm.service.app import create_app
from sncm.service.dataplane import DataPlane
from sncm.service.metrics import METRIC_NAMES
from sncm.service.monitor import SteeringMonitor
from sncm.service.settings import Settings

__all__ = [
    "METRIC_NAMES",
    "BundleRunner",
    "DataPlane",
    "RuntimeOptions",
    "Settings",
    "SteeringMonitor",
    "create_app",
]

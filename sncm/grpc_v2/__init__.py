"""The gRPC wire contract: the Open Inference Protocol's messages and grpc.health.v1, built from the
committed descriptor set (``protocol.desc``, compiled from ``inference.proto`` and ``health.proto``
by ``make proto``) in a private descriptor pool.

A private pool, not generated ``*_pb2`` modules: a process that also imports a client library
registering the same full names (``tritonclient.grpc`` defines ``inference.ModelInferRequest`` in
the default pool) would otherwise fail with a duplicate-symbol error; and nothing here needs protoc
at run time. ``messages["ModelInferRequest"]`` is a protobuf message class; ``INFERENCE_SERVICE`` and
``HEALTH_SERVICE`` are the services' full names (the method paths' first part).
"""

from __future__ import annotations

from pathlib import Path

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

HERE = Path(__file__).parent
DESCRIPTOR_SET = HERE / "protocol.desc"
PROTO_FILES = ("inference.proto", "health.proto")
INFERENCE_SERVICE = "inference.GRPCInferenceService"
HEALTH_SERVICE = "grpc.health.v1.Health"


def _load(path: Path) -> tuple[descriptor_pool.DescriptorPool, dict[str, type]]:
    files = descriptor_pb2.FileDescriptorSet.FromString(path.read_bytes())
    pool = descriptor_pool.DescriptorPool()
    classes: dict[str, type] = {}
    for f in files.file:
        pool.Add(f)
    for f in files.file:
        fd = pool.FindFileByName(f.name)
        for name, desc in fd.message_types_by_name.items():
            classes[name] = message_factory.GetMessageClass(desc)
    return pool, classes


POOL, messages = _load(DESCRIPTOR_SET)


def method(service: str, name: str) -> tuple[type, type]:
    """(request class, response class) of ``service``'s RPC ``name``, from the descriptors."""
    m = POOL.FindServiceByName(service).FindMethodByName(name)
    return message_factory.GetMessageClass(m.input_type), message_factory.GetMessageClass(m.output_type)

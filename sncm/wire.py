"""The HTTP wire contract, written once: the service parses it and ``sncm.clients`` speaks it.

Tensor names (image, speed, features, action) are in ``sncm.frame``; this module holds the rest.
"""

from __future__ import annotations

from typing import Literal

ImageFormat = Literal["raw", "png", "jpeg"]
IMAGE_FORMATS: tuple[str, ...] = ("raw", "png", "jpeg")
# The binary /act form: the body's media type says how the frame is encoded.
MEDIA_TYPES: dict[ImageFormat, str] = {
    "raw": "application/octet-stream",
    "png": "image/png",
    "jpeg": "image/jpeg",
}
FORMAT_OF_MEDIA_TYPE: dict[str, ImageFormat] = {v: k for k, v in MEDIA_TYPES.items()}
JSON_TYPE = "application/json"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"

# What a client may send for the monitor, beside each frame (/act's JSON fields and binary query, OIP's
# request parameters over HTTP and gRPC): the vehicle, and the frame's simulation time [s], monotone per
# agent (OIP: a number for a one-frame request, or a list / comma-separated string of one per frame).
AGENT_FIELD = "agent_id"
TIMESTAMP_FIELD = "timestamp"
# The optional route hint: the heading change [deg, > 0 = left] the client's route plans over the current
# command's stretch (from the route's heading where this command began to its heading where the command
# will end), summed along the route, not wrapped (a roundabout's left to its third exit is about +270;
# at most 360 either way). Junction commands only: on follow_lane frames it is accepted and ignored.
# The monitor judges a junction passage that carries one on |implied heading change - hint| (the last
# hint of the passage counts); without one, on the demonstrations' intervals. Malformed: a 422 naming
# the field, nothing served or recorded. OIP: like timestamp (a number, a list or a comma string).
ROUTE_HINT_FIELD = "route_heading_deg"

# Open Inference Protocol (KServe v2)
OIP_MODEL = "sncm"  # /v2/models/sncm
OIP_COMMAND = "command"  # INT32 or INT64 [B] CIL codes (an input besides image and speed)
OIP_CONSISTENCY = "consistency"  # FP32 [B]: P(command | steer) from the priors (an output besides action)
OIP_HEADER_LENGTH = "Inference-Header-Content-Length"  # binary tensor extension: JSON header length
OIP_EXTENSIONS = ("binary_tensor_data",)

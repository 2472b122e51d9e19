"""The log's channel table: one channel per catalogue record type (JSON, schema from
messages.json_schema, schema encoding "jsonschema") and RawImage channels for crops and frames."""

from __future__ import annotations

import json
from dataclasses import dataclass

from aerodisp import messages
from aerodisp.logbook import images

JSON_SCHEMA_ENCODING = "jsonschema"
JSON_MESSAGE_ENCODING = "json"
IMAGE_SCHEMA_ENCODING = "ros2msg"
IMAGE_MESSAGE_ENCODING = "cdr"

FULL_RGB_TOPIC = "/camera/full/rgb"
FULL_DEPTH_TOPIC = "/camera/full/depth"
FULL_FRAME_ID = "full"


def crop_topic(target: str, kind: str) -> str:
    """Topic of one target's crops (crop_layout "per_target"); kind is "rgb" or "depth"."""
    return f"/camera/crop/{target}/{kind}"


def mosaic_topic(kind: str) -> str:
    """Topic of the per-frame mosaic of every target's crop (crop_layout "mosaic")."""
    return f"/camera/crops/{kind}"


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: tuple[tuple[str, str], ...] = ()


def record_channel(cls: type) -> ChannelSpec:
    meta: tuple[tuple[str, str], ...] = ()
    if cls is messages.SimTruth:
        meta = (("simulated", "true"),)
    return ChannelSpec(cls.TOPIC, cls.SCHEMA_NAME, JSON_SCHEMA_ENCODING,
                       json.dumps(messages.json_schema(cls), separators=(",", ":")).encode(),
                       JSON_MESSAGE_ENCODING, meta)


def image_channel(topic: str, encoding: str) -> ChannelSpec:
    """A RawImage channel; `encoding` is a RawImage encoding or images.PLANAR_BGR (sent as mono8, with a
    "pixels" entry that tells images.tiles how to read it back)."""
    if encoding == "16UC1":
        meta = (("encoding", "16UC1"), ("depth_units_per_mm", str(images.DEPTH_UNITS_PER_MM)))
    elif encoding == images.PLANAR_BGR:
        meta = (("encoding", "mono8"), ("pixels", images.PLANAR_BGR), ("planes", "B, G, R from top to bottom"))
    else:
        meta = (("encoding", encoding),)
    return ChannelSpec(topic, images.RAW_IMAGE_SCHEMA_NAME, IMAGE_SCHEMA_ENCODING,
                       images.RAW_IMAGE_SCHEMA.encode(), IMAGE_MESSAGE_ENCODING, meta)


RECORD_CHANNELS: dict[type, ChannelSpec] = {cls: record_channel(cls) for cls in messages.CATALOGUE}
TOPIC_TO_RECORD: dict[str, type] = {cls.TOPIC: cls for cls in messages.CATALOGUE}

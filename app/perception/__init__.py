"""Perception: capture -> world cloud -> table plane -> object clusters -> Z_O, Z_E."""

from app.perception.cloud import backproject, transform_points, voxel_downsample
from app.perception.pipeline import (
    ObjectCloud,
    PerceptionConfig,
    PerceptionResult,
    TablePlane,
    perceive,
    table_frame_from_capture,
)

__all__ = [
    "ObjectCloud",
    "PerceptionConfig",
    "PerceptionResult",
    "TablePlane",
    "backproject",
    "perceive",
    "table_frame_from_capture",
    "transform_points",
    "voxel_downsample",
]

"""Data: the scene schema, geometry, data sources (synthetic and real) and the clip DataModule."""

from united.data.schema import (
    AGENT_CLASSES,
    MAP_CLASSES,
    POLYGON_LAYERS,
    Agents,
    Cameras,
    Clip,
    Command,
    EgoFuture,
    EgoState,
    Frame,
    FrameSource,
    MapData,
    SchemaError,
)

__all__ = [
    "AGENT_CLASSES",
    "MAP_CLASSES",
    "POLYGON_LAYERS",
    "Agents",
    "Cameras",
    "Clip",
    "Command",
    "EgoFuture",
    "EgoState",
    "Frame",
    "FrameSource",
    "MapData",
    "SchemaError",
]

"""Event layer: streams, dense representations, the DVS emulator and file I/O."""
from .stream import EventStream, MAX_SPAN_US, stack_streams
from .represent import (
    CountConfig,
    PREIConfig,
    TimeSurfaceConfig,
    VoxelGridConfig,
    event_count,
    prei,
    prei_from_activity,
    time_surface,
    voxel_grid,
)

__all__ = [
    "EventStream",
    "MAX_SPAN_US",
    "stack_streams",
    "PREIConfig",
    "TimeSurfaceConfig",
    "CountConfig",
    "VoxelGridConfig",
    "prei",
    "prei_from_activity",
    "time_surface",
    "event_count",
    "voxel_grid",
]

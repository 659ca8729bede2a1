"""Event layer: streams, dense representations, the DVS emulator, event sources and file I/O."""
from .stream import EventStream, MAX_SPAN_US, stack_streams
from .dvs import DVSConfig, DVSState, dvs, dvs_prei, dvs_prei_history, init_sensor
from .source import EVENT_SOURCES, SOURCE_CHANNELS, EventSource, dvs_source
from .io import iter_windows, load_events, load_h5, load_npz, load_txt, save_h5, save_npz, save_txt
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
    "DVSConfig",
    "DVSState",
    "init_sensor",
    "dvs",
    "dvs_prei",
    "dvs_prei_history",
    "EVENT_SOURCES",
    "SOURCE_CHANNELS",
    "EventSource",
    "dvs_source",
    "load_events",
    "iter_windows",
    "load_npz",
    "load_h5",
    "load_txt",
    "save_npz",
    "save_h5",
    "save_txt",
]

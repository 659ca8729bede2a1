"""Event sources: the event-side observation model of an environment, its kinds and channel counts.

An event source turns the camera frames of one control step into one event map ``(H, W, C)``
float32 in [0, 1] (pure functions, jit / vmap-able).  Kinds (:data:`EVENT_SOURCES`):

* ``dvs_prei`` -- the DVS emulator + fused PREI (:func:`dvs_source`; the env's event camera
  by default), C = 3;
* ``learned_prei`` / ``learned_ts`` -- the frozen RGB-to-event simulator's PREI / time-surface
  head (``rgb2event.make_event_source``), C = 3 / 2.

:data:`SOURCE_REPR` names the representation each kind's maps are (a policy's ``event_repr``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import jax.numpy as jnp

from .dvs import DVSConfig, dvs_prei, init_sensor
from .represent import PREIConfig

__all__ = [
    "DVS_PREI", "LEARNED_PREI", "LEARNED_TS", "EVENT_SOURCES", "LEARNED_SOURCES", "SOURCE_CHANNELS", "SOURCE_REPR",
    "LEARNED_OF_REPR", "DEFAULT_EVENT_SOURCES", "EVENT_CAMERAS", "EVENT_FRAME_MODES", "sources_of_repr", "EventSource", "dvs_source",
]

DVS_PREI, LEARNED_PREI, LEARNED_TS = "dvs_prei", "learned_prei", "learned_ts"
SOURCE_CHANNELS = {DVS_PREI: 3, LEARNED_PREI: 3, LEARNED_TS: 2}  # kind -> C of its maps
SOURCE_REPR = {DVS_PREI: "prei", LEARNED_PREI: "prei", LEARNED_TS: "time_surface"}  # kind -> what its maps are
EVENT_SOURCES = tuple(SOURCE_CHANNELS)
LEARNED_SOURCES = (LEARNED_PREI, LEARNED_TS)
LEARNED_OF_REPR = {SOURCE_REPR[k]: k for k in LEARNED_SOURCES}  # event_repr -> the simulator head making it
DEFAULT_EVENT_SOURCES = {"prei": DVS_PREI}  # {obs / demo field: kind} of an env with its own DVS
# where the DVS sits (EnvConfig / PolicyConfig.event_camera): beside the static agentview camera (the paper's
# setting, the default) or on the wrist, looking along the wrist camera (docs/env.md "Event camera placement")
EVENT_CAMERAS = ("agentview", "wrist")
# how the DVS gets its sub-frames (EnvConfig / RunConfig.event_frames): each rendered, or interpolated in log
# intensity from one render per control step (events.upsample)
EVENT_FRAME_MODES = ("render", "interp")


def sources_of_repr(event_repr: str) -> tuple:
    """The kinds whose maps are ``event_repr`` ('prei' or 'time_surface'; () for any other)."""
    return tuple(k for k in EVENT_SOURCES if SOURCE_REPR[k] == event_repr)


@dataclasses.dataclass(frozen=True)
class EventSource:
    """An event-side observation model for an environment (pure functions, jit/vmap-able).

    kind: one of :data:`EVENT_SOURCES`; channels: C of the map; history: control-rate RGB
    frames the learned kinds look at (1 for ``dvs_prei``).
    init(key, first_frame (H, W, 3), t0_us) -> carry: a DVSState (``dvs_prei``) or the
      causal frame buffer ``(history, H, W, 3)`` filled with ``first_frame`` (learned kinds).
    step(carry, frames (F, H, W, 3), ts_us (F,)) -> (map (H, W, C) float32 in [0, 1], carry):
      one control step; ``frames`` are the step's camera frames (DVS rate) ending at the
      control instant.  The learned kinds push ``frames[-1]`` (the current control-rate
      frame) into the buffer and apply the frozen predictor to it; they never see a later
      frame.
    predict(frames_hist (history, H, W, 3)) -> (H, W, C): the frozen predictor itself
      (learned kinds; None for ``dvs_prei``).
    """

    kind: str
    channels: int
    history: int
    init: Callable
    step: Callable
    predict: Optional[Callable]


def dvs_source(dvs_cfg: Optional[DVSConfig] = None, prei_cfg: Optional[PREIConfig] = None, *,
               gain: float = 1.0) -> EventSource:
    """The DVS emulator + fused PREI as the event source ``dvs_prei`` (C = 3, history 1).

    ``gain``: the irradiance the sensor sees relative to the rendered frames (< 1: the event
    camera in the dark, ``sim.env.dark_event_model``); init and step see ``gain * frames``
    (the frames themselves at ``gain == 1``).  The carry is the emulator's DVSState."""
    dcfg = DVSConfig() if dvs_cfg is None else dvs_cfg
    pcfg = PREIConfig() if prei_cfg is None else prei_cfg
    if not isinstance(dcfg, DVSConfig) or not isinstance(pcfg, PREIConfig):
        raise ValueError(f"dvs_cfg / prei_cfg must be a DVSConfig / PREIConfig, got {type(dcfg).__name__} / "
                         f"{type(pcfg).__name__}")
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not math.isfinite(gain) or gain <= 0:
        raise ValueError(f"gain must be a finite number > 0, got {gain!r}")

    def seen(frames):
        return frames if gain == 1.0 else frames * jnp.float32(gain)

    def init(key, first_frame, t0_us=0):
        return init_sensor(key, seen(first_frame), jnp.asarray(t0_us, jnp.int32), dcfg)

    def step(carry, frames, ts_us):
        return dvs_prei(seen(frames), ts_us, cfg=dcfg, prei_cfg=pcfg, state=carry)

    return EventSource(kind=DVS_PREI, channels=SOURCE_CHANNELS[DVS_PREI], history=1, init=init, step=step,
                       predict=None)

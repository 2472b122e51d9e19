"""The frame-source interface. Every camera backend (sim, replay, oak) yields `Frame`s.

A new camera is a new backend module implementing `FrameSource`, never an `if` in the pipeline.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from aerodisp.measure.camera import CameraModel


class CaptureError(RuntimeError):
    """A frame source cannot start or continue; the message is one line for the operator."""


@dataclass(slots=True)
class Frame:
    """One synchronized capture.

    rgb: HxWx3 uint8, BGR (OpenCV order), as captured (distorted).
    depth_mm: HxW float32 on the same pixel grid as rgb, depth along the optical axis in mm,
        0 where there is no depth; None when no depth frame was paired with this RGB frame.
    t_mono_ns: capture instant (mid-exposure; middle row for a rolling shutter), host monotonic.
    """

    rgb: np.ndarray
    depth_mm: np.ndarray | None
    t_mono_ns: int
    seq: int
    camera: CameraModel
    depth_skew_ns: int | None = None  # depth timestamp minus RGB timestamp, when paired
    extra: dict = field(default_factory=dict)  # source-specific (e.g. sim truth), never used by measure


class FrameSource(Protocol):
    camera: CameraModel

    def frames(self) -> Iterator[Frame]:
        """Yield frames until the source ends or close() is called."""
        ...

    def close(self) -> None: ...

    @property
    def stats(self) -> dict[str, int]:
        """Counters: frames, dropped, unpaired, unreadable."""
        ...


class SourceCounters:
    """The counters every frame source keeps, read through `stats` (a copy)."""

    COUNTERS = ("frames", "dropped", "unpaired", "unreadable")

    def _reset_stats(self) -> None:
        self._stats = dict.fromkeys(self.COUNTERS, 0)

    @property
    def stats(self) -> dict[str, int]:
        return dict(self._stats)

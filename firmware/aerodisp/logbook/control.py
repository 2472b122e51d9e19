"""What the rest of the payload may ask of the logbook: start/stop a recording segment and read
the storage state. The MAVLink camera component and the supervisor use only this."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True, slots=True)
class StorageStatus:
    total_bytes: int
    free_bytes: int
    used_bytes: int  # bytes of logs under the log directory
    recording: bool
    recording_time_s: float  # of the current segment, 0 when idle
    segment: str | None  # name of the current segment folder
    ok: bool  # False once storage is full or failing: new segments are refused
    reason: str = ""  # why not ok, one line


class RecordingControl(Protocol):
    def start_segment(self, reason: str) -> tuple[bool, str]:
        """Start a segment; (False, why) when refused (disk full, write error). Idempotent."""
        ...

    def stop_segment(self, reason: str) -> tuple[bool, str]:
        """Finish the current segment (files closed with index, manifest written)."""
        ...

    def storage(self) -> StorageStatus: ...

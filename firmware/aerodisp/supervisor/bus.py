"""The in-process bus: every catalogue record published once, fanned out to its subscribers.

Subscribers must not block (the recorder queues, the downlink keeps ring buffers); a subscriber
that raises is counted and unsubscribed from nothing: one bad consumer never stops measurement.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any


class Bus:
    def __init__(self) -> None:
        self._subs: list[tuple[Callable[[Any], None], tuple[type, ...] | None]] = []
        self._lock = threading.Lock()
        self.published = 0
        self.subscriber_errors = 0
        self.last_error = ""

    def subscribe(self, fn: Callable[[Any], None], *types: type) -> None:
        with self._lock:
            self._subs = [*self._subs, (fn, types or None)]

    def publish(self, record: Any) -> None:
        self.published += 1
        for fn, types in self._subs:  # copy-on-write list: safe to iterate unlocked
            if types is not None and not isinstance(record, types):
                continue
            try:
                fn(record)
            except Exception as e:  # noqa: BLE001 - a consumer's fault must not stop the producer
                self.subscriber_errors += 1
                self.last_error = f"{getattr(fn, '__qualname__', fn)}: {type(e).__name__}: {e}"

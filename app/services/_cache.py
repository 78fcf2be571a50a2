"""A small thread-safe LRU cache for computed results, keyed by data version."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

_MISSING = object()


class ResultCache:
    """Least-recently-used cache. Keys include a data version, so entries never go stale:
    a write bumps the version and old entries simply age out."""

    def __init__(self, maxsize: int = 256) -> None:
        self.maxsize = maxsize
        self._data: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        self._inflight: dict[Hashable, threading.Lock] = {}
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable) -> Any:
        """The cached value, or ``None``."""
        with self._lock:
            value = self._data.get(key, _MISSING)
            if value is _MISSING:
                self.misses += 1
                return None
            self._data.move_to_end(key)
            self.hits += 1
            return value

    def put(self, key: Hashable, value: Any) -> None:
        """Remember ``value`` (a maxsize of 0 disables the cache)."""
        if self.maxsize <= 0:
            return
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self.maxsize:
                self._data.popitem(last=False)

    def get_or_compute(self, key: Hashable, compute: Callable[[], tuple[Any, bool]]) -> Any:
        """The cached value, or ``compute()``'s; concurrent callers of one key compute once.

        ``compute`` returns ``(value, cacheable)``: a value read while the data changed
        underneath is returned but not kept.
        """
        value = self.get(key)
        if value is not None:
            return value
        with self._lock:
            gate = self._inflight.setdefault(key, threading.Lock())
        with gate:
            value = self.get(key)
            if value is not None:
                return value
            try:
                value, cacheable = compute()
            finally:
                with self._lock:
                    self._inflight.pop(key, None)
            if cacheable:
                self.put(key, value)
            return value

    def clear(self) -> None:
        """Forget everything."""
        with self._lock:
            self._data.clear()

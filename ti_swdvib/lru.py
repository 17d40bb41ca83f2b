"""A bounded least-recently-used store for what a process computes once per input and
reuses (isotropic fits, onset corrections, meshes)."""
from __future__ import annotations

import math
from collections import OrderedDict


class LRU:
    """At most ``size`` entries, and at most ``limit`` in all of ``weigh(value)`` (e.g.
    cells); the least recently used go first, but the newest entry always stays."""

    def __init__(self, size: int, limit: float = math.inf, weigh=lambda value: 0):
        self.size, self.limit, self.weigh = int(size), limit, weigh
        self._items: OrderedDict = OrderedDict()

    def get(self, key):
        """The value kept for ``key`` (now the most recently used), or None."""
        value = self._items.get(key)
        if value is not None:
            self._items.move_to_end(key)
        return value

    def put(self, key, value) -> None:
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > 1 and (len(self._items) > self.size or sum(
                self.weigh(v) for v in self._items.values()) > self.limit):
            self._items.popitem(last=False)

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)

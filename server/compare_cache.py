"""The comparison table, memoised on its exact inputs (issue 23's load: the read routes stay fast).

:func:`server.compare.compare` bootstraps a 95% interval for every row of the table, thousands of
resamples each: about three quarters of the CPU the dashboard spent under 50 polling clients. The
table is :func:`server.compare.compare_table` of a :class:`~server.store.crud.CompareInputs`, a pure
function of it (the bootstrap is seeded), and :func:`server.store.crud.compare_inputs` is the one
read of those inputs — every succeeded run's grouping columns, name and final metrics, and their
final-evaluation episode lengths — in a few milliseconds. The inputs are the key and a table is
computed from the very inputs it is stored under, so the key cannot miss a value the table reads
(issue 38: the key used to be a second query mirroring by hand what the table read). A finished,
renamed, deleted or re-evaluated run changes the inputs and so the table.

The key is the inputs themselves (not a digest), so a hit is never a wrong table. Concurrent
requests for the same inputs wait for one computation instead of each running the bootstrap. The
table's JSON (what the route sends) is kept beside it, encoded once: :meth:`CompareCache.json`.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from pydantic import TypeAdapter

from server.compare import CompareTable, compare_table
from server.store import crud
from server.store.crud import CompareInputs

_TABLE_JSON = TypeAdapter(CompareTable)  # as FastAPI answers a route whose response_model it is

MAX_TABLES = 32  # distinct (groups, ids, inputs) kept, least recently used dropped first


class CompareCache:
    """An LRU of comparison tables keyed by their inputs (module doc); thread-safe."""

    def __init__(self, size: int = MAX_TABLES) -> None:
        self.size = size
        self._tables: OrderedDict[CompareInputs, CompareTable] = OrderedDict()
        self._lock = threading.Lock()
        self._computing: dict[CompareInputs, threading.Lock] = {}
        self._json: dict[CompareInputs, bytes] = {}  # the JSON of the tables kept, by the same key
        self.hits = self.misses = 0

    def _get(self, key: CompareInputs) -> CompareTable | None:
        with self._lock:
            table = self._tables.get(key)
            if table is not None:
                self._tables.move_to_end(key)
                self.hits += 1
            return table

    def table(self, db: Any, *, groups: Sequence[str] = (), ids: Sequence[int] = ()) -> CompareTable:
        """``compare(db, groups=groups, ids=ids)``, computed only for inputs not seen before
        (``db``: a store session or connection)."""
        return self._table(crud.compare_inputs(db, groups=groups, ids=ids))

    def cached_json(self, db: Any, *, groups: Sequence[str] = (), ids: Sequence[int] = ()) -> bytes | None:
        """:meth:`json` when it is already kept (a read of the inputs, no bootstrap), else None."""
        return self._cached(crud.compare_inputs(db, groups=groups, ids=ids))

    def _cached(self, key: CompareInputs) -> bytes | None:
        with self._lock:
            body = self._json.get(key)
        if body is not None and key in self._tables:
            self._get(key)  # counts the hit, keeps the table recent
            return body
        return None

    def json(self, db: Any, *, groups: Sequence[str] = (), ids: Sequence[int] = ()) -> bytes:
        """The JSON of :meth:`table` as the route sends it, encoded once per table."""
        key = crud.compare_inputs(db, groups=groups, ids=ids)
        body = self._cached(key)
        if body is not None:
            return body
        table = self._table(key)
        body = _TABLE_JSON.dump_json(table, by_alias=True)
        with self._lock:
            if key in self._tables:
                self._json[key] = body
        return body

    def _table(self, key: CompareInputs) -> CompareTable:
        table = self._get(key)
        if table is not None:
            return table
        with self._lock:
            gate = self._computing.setdefault(key, threading.Lock())
        with gate:  # one computation per key; the others wait for it and read its result
            table = self._get(key)
            if table is not None:
                return table
            table = compare_table(key)  # from the key itself: exactly the values it is stored under
            with self._lock:
                self.misses += 1
                self._tables[key] = table
                while len(self._tables) > self.size:
                    dropped, _ = self._tables.popitem(last=False)
                    self._json.pop(dropped, None)
                self._computing.pop(key, None)
        return table


# One for the process: the key is the inputs themselves, so servers over different files share it safely.
CACHE = CompareCache()

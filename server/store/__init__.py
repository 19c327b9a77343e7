"""The store: every read and write of runs, events, metrics, episodes and artifacts (issue 38).

One package is the door to the database; nothing outside it imports a session, a ``select`` or
writes SQL (``tests/server/test_store_door.py`` fails when a module does).

- :mod:`server.store.db`: engines (SQLite or PostgreSQL), read and write sessions, the schema and
  its versions.
- :mod:`server.store.crud`: the queries, keyword-only, one transaction each.
- :mod:`server.store.run_store`: what a worker does to its run (:class:`RunStore`, :class:`SQLStore`,
  :func:`apply_batch`, run tokens); re-exported here.
"""

from server.store.run_store import (
    NOT_FETCHED,
    NOT_FETCHED_DIRS,
    ArtifactRow,
    Batch,
    RunStore,
    SQLStore,
    apply_batch,
    episode_row,
    file_row,
    finish_run,
    hash_token,
    make_run_token,
    parse_run_token,
    run_files,
    sha256_file,
    token_matches,
)

__all__ = [
    "NOT_FETCHED",
    "NOT_FETCHED_DIRS",
    "ArtifactRow",
    "Batch",
    "RunStore",
    "SQLStore",
    "apply_batch",
    "episode_row",
    "file_row",
    "finish_run",
    "hash_token",
    "make_run_token",
    "parse_run_token",
    "run_files",
    "sha256_file",
    "token_matches",
]

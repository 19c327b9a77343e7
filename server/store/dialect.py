"""The three SQL constructs SQLite and PostgreSQL spell differently, each written once as a
SQLAlchemy expression that both dialects compile (issue 38).

- :func:`json_doc`: a JSON text column as SQLAlchemy's JSON type, so ``json_doc(col)[("a2c", "lr")]``
  is a config field by path: SQLite ``JSON_EXTRACT(col, '$."a2c"."lr"')``, PostgreSQL
  ``CAST(col AS JSONB) #> '{a2c, lr}'`` (the column stays TEXT on both: its bytes are served as stored).
- :func:`json_equals`: a config field (by path, through the JSON type above) equal to a JSON scalar:
  SQLite compares both as the SQL values ``JSON_EXTRACT`` gives, PostgreSQL both as JSONB (on both
  ``1 = 1.0``; a field of another type is no match, never an error).
- :func:`json_agg`: an aggregate building a JSON array in SQL (``json_group_array`` in SQLite, which
  keeps the rows' order; ``json_agg(… [ORDER BY …])`` in PostgreSQL), and :func:`json_row`, one JSON
  array of values (``json_array`` / ``json_build_array``), so 100k metric points cost no Python object
  each on either database.

And one planner setting: :func:`index_order_only`, PostgreSQL's counterpart of naming an index (SQLite
keeps to the covering index by itself).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import JSON, Boolean, Connection, String, text, type_coerce
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.sql.elements import ColumnElement
from sqlalchemy.sql.functions import FunctionElement

JSON_TYPE = JSON(none_as_null=True).with_variant(JSONB(none_as_null=True), "postgresql")


class _JsonDoc(FunctionElement[Any]):
    """A TEXT column holding JSON, typed as JSON (:func:`json_doc`)."""

    type = JSON_TYPE
    inherit_cache = True
    name = "json_doc"


@compiles(_JsonDoc)
def _json_doc_sqlite(element: _JsonDoc, compiler: Any, **kw: Any) -> str:
    return compiler.process(element.clauses, **kw)  # SQLite's JSON functions read the text itself


@compiles(_JsonDoc, "postgresql")
def _json_doc_pg(element: _JsonDoc, compiler: Any, **kw: Any) -> str:
    return f"CAST({compiler.process(element.clauses, **kw)} AS JSONB)"


def json_doc(column: Any) -> ColumnElement[Any]:
    """``column`` (TEXT of a JSON document) as SQLAlchemy's JSON type: index it by a path tuple."""
    return _JsonDoc(column)


class _JsonEquals(FunctionElement[bool]):
    """(the JSON type's path expression, the value's JSON text): :func:`json_equals`."""

    type = Boolean()
    inherit_cache = True
    name = "json_equals"


@compiles(_JsonEquals)
def _json_equals_sqlite(element: _JsonEquals, compiler: Any, **kw: Any) -> str:
    # both sides as SQL values (JSON_EXTRACT of a scalar): 1 = 1.0, 'reach' = 'reach', true = 1. The
    # document and the path (its bind rendered '$."a2c"."lr"' by the JSON type) are the JSON type's own;
    # only the comparison skips the JSON_QUOTE it adds around a JSON-typed side ('1.0' != '1').
    at, value = list(element.clauses)
    doc, path = compiler.process(at.left, **kw), compiler.process(at.right, **kw)
    return f"(JSON_EXTRACT({doc}, {path}) = JSON_EXTRACT({compiler.process(value, **kw)}, '$'))"


@compiles(_JsonEquals, "postgresql")
def _json_equals_pg(element: _JsonEquals, compiler: Any, **kw: Any) -> str:
    # both sides JSONB (numbers compare as numbers: 1 = 1.0); a field of another type never errors
    at, value = list(element.clauses)
    return f"({compiler.process(at, **kw)} = CAST({compiler.process(value, **kw)} AS JSONB))"


def json_equals(column: Any, path: tuple[str | int, ...], value: Any) -> ColumnElement[bool]:
    """The JSON document in ``column`` holds the scalar ``value`` at ``path`` (compared as JSON
    values on both dialects; ``value`` is sent as its JSON text)."""
    at = json_doc(column)[path]
    return _JsonEquals(at, type_coerce(json.dumps(value), String))


class json_agg(FunctionElement[Any]):  # noqa: N801  (used like func.*)
    """``json_agg(expr, *order_by)``: the JSON array (as text) of ``expr`` over a group, in
    ``order_by`` order, or without it in the order the rows come (SQLite always: the scan's order, which
    the query makes the same)."""

    type = String()
    inherit_cache = True
    name = "json_agg"


@compiles(json_agg)
def _json_agg_sqlite(element: json_agg, compiler: Any, **kw: Any) -> str:
    # json_group_array takes the rows in the order the scan hands them over: the covering index's
    # (run_id, key, step) for metric rows, which the query names with INDEXED BY.
    expr = list(element.clauses)[0]
    return f"json_group_array({compiler.process(expr, **kw)})"


@compiles(json_agg, "postgresql")
def _json_agg_pg(element: json_agg, compiler: Any, **kw: Any) -> str:
    # as text: psycopg would parse a json value into Python objects, one per point. Without order_by the
    # input's order (json_agg has no combine function, so no parallel plan splits it).
    expr, *order = list(element.clauses)
    by = ", ".join(compiler.process(o, **kw) for o in order)
    return f"CAST(json_agg({compiler.process(expr, **kw)}{f' ORDER BY {by}' if by else ''}) AS TEXT)"


@contextmanager
def index_order_only(conn: Connection) -> Iterator[None]:
    """Within ``conn``'s transaction, PostgreSQL plans without a sort node (``enable_sort`` off, put back
    as it was once the block ends without an error), so a query whose order an index gives is read off
    that index whatever the row estimate says; on SQLite nothing to do."""
    if conn.dialect.name != "postgresql":
        yield
        return
    was = conn.execute(text("SELECT current_setting('enable_sort')")).scalar_one()
    conn.execute(text("SELECT set_config('enable_sort', 'off', true)"))
    yield  # a read that raised leaves an aborted transaction, and the LOCAL setting ends with it
    conn.execute(text("SELECT set_config('enable_sort', :v, true)"), {"v": was})


class json_row(FunctionElement[Any]):  # noqa: N801
    """One JSON array of these values."""

    type = String()
    inherit_cache = True
    name = "json_row"


@compiles(json_row)
def _json_row_sqlite(element: json_row, compiler: Any, **kw: Any) -> str:
    return f"json_array({compiler.process(element.clauses, **kw)})"


@compiles(json_row, "postgresql")
def _json_row_pg(element: json_row, compiler: Any, **kw: Any) -> str:
    return f"json_build_array({compiler.process(element.clauses, **kw)})"

"""One door to the database (issue 38): no module of ``server/`` or ``april/`` outside the store
package (``server/store/``) imports a query, a session or an engine factory, or runs SQL itself.

Read from the source (the AST), so a query added anywhere else fails here before it ships. Allowed
outside the store: the table definitions (``server/models.py``, which SQLModel's fields need), the
``Engine`` type in annotations and ``sqlalchemy.exc`` (an error a caller catches)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STORE = ROOT / "server" / "store"
TABLES = ROOT / "server" / "models.py"
ALLOWED_NAMES = {"Engine"}  # a type in signatures: the store hands engines out
ALLOWED_MODULES = {"sqlalchemy.exc"}
DB_PACKAGES = ("sqlalchemy", "sqlmodel", "psycopg", "sqlite3")
# calls that run SQL or drive a session: on anything but the store's own objects they mean a query
SQL_CALLS = {"exec", "exec_driver_sql", "execute", "executemany", "scalars", "begin_nested"}
# a session's ORM calls on a table row: session.get(Episode, id), session.add(Run(...)), session.delete(run)
TABLE_CLASSES = {"Run", "Metric", "Episode", "Artifact", "Event", "SchemaVersion"}
ORM_CALLS = {"get", "add", "add_all", "merge", "delete", "refresh"}


def _names_a_table(arg: ast.expr) -> bool:
    if isinstance(arg, ast.Call):
        arg = arg.func
    return isinstance(arg, ast.Name) and arg.id in TABLE_CLASSES


def _modules() -> list[Path]:
    files = sorted((ROOT / "server").rglob("*.py")) + sorted((ROOT / "april").rglob("*.py"))
    return [p for p in files if not p.is_relative_to(STORE) and p != TABLES]


def _problems(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: list[str] = []
    where = path.relative_to(ROOT)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in DB_PACKAGES and alias.name not in ALLOWED_MODULES:
                    out.append(f"{where}:{node.lineno} imports {alias.name}")
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] in DB_PACKAGES and node.module not in ALLOWED_MODULES:
                bad = [a.name for a in node.names if a.name not in ALLOWED_NAMES]
                if bad:
                    out.append(f"{where}:{node.lineno} imports {', '.join(bad)} from {node.module}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in SQL_CALLS
        ):
            out.append(f"{where}:{node.lineno} calls .{node.func.attr}(…)")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ORM_CALLS
              and node.args and _names_a_table(node.args[0])):  # fmt: skip
            out.append(f"{where}:{node.lineno} calls .{node.func.attr}({ast.unparse(node.args[0])[:40]}…)")
    return out


def test_no_module_outside_the_store_queries_the_database() -> None:
    modules = _modules()
    assert len(modules) > 50 and any(p.name == "compare.py" for p in modules)
    problems = [p for path in modules for p in _problems(path)]
    assert not problems, "queries outside server/store/:\n" + "\n".join(problems)


def test_the_check_catches_a_query_outside_the_store(tmp_path: Path) -> None:
    """The check itself can fail: the ways a query crept in before issue 38 are each caught."""
    cases = {
        "from sqlmodel import Session, select\n": "imports Session, select from sqlmodel",
        "from sqlalchemy import Engine, text\n": "imports text from sqlalchemy",
        "import sqlalchemy.orm\n": "imports sqlalchemy.orm",
        "def f(s):\n    return s.exec(1)\n": "calls .exec(",
        "def f(c):\n    c.exec_driver_sql('SELECT 1')\n": "calls .exec_driver_sql(",
        "def f(s, i):\n    return s.get(Episode, i)\n": "calls .get(Episode",
        "def f(s):\n    s.add(Run(name='x'))\n": "calls .add(Run(",
    }
    for source, expected in cases.items():
        path = ROOT / "server" / "_door_probe.py"
        try:
            path.write_text(source)
            got = _problems(path)
        finally:
            path.unlink()
        assert got and expected in got[0], (source, got)
    ok = ROOT / "server" / "_door_probe.py"
    try:
        ok.write_text("from sqlalchemy import Engine\nfrom sqlalchemy.exc import OperationalError\n")
        assert _problems(ok) == []
    finally:
        ok.unlink()

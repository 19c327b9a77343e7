"""web/src/api_types.ts is generated from the live OpenAPI schema (issue 25): regenerated into a
temporary file it must equal the committed one, and the page's named aliases (types.ts) must compile.

When this fails, the server's models or routes changed without `make types` (or `npm run types`)."""

from __future__ import annotations

import difflib
import subprocess
import sys
from pathlib import Path

import pytest

from tests.web.conftest import WEB, npm_ready

pytestmark = pytest.mark.browser  # needs web/node_modules (openapi-typescript), like the Vitest suite

ROOT = WEB.parent
COMMITTED = WEB / "src" / "api_types.ts"


def test_generated_api_types_are_not_stale(tmp_path: Path) -> None:
    why = npm_ready()
    if why:
        pytest.fail(why)
    fresh = tmp_path / "api_types.ts"
    schema = tmp_path / "openapi.json"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_types.py"), "--out", str(fresh), "--schema", str(schema)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)  # fmt: skip
    new, old = fresh.read_text(), COMMITTED.read_text()
    assert "export interface components" in new and '"/api/metrics/catalogue"' in new
    if new != old:
        diff = "".join(
            difflib.unified_diff(old.splitlines(True), new.splitlines(True), "committed", "generated", n=1)
        )
        pytest.fail(f"web/src/api_types.ts is stale: run `make types` and commit it.\n{diff[:4000]}")


def test_a_model_change_makes_the_check_fail(tmp_path: Path) -> None:
    """The comparison can fail: the same generator over a schema with one field renamed differs."""
    why = npm_ready()
    if why:
        pytest.fail(why)
    import json

    schema = tmp_path / "openapi.json"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_types.py"), "--out", str(tmp_path / "a.ts"), "--schema", str(schema)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)  # fmt: skip
    doc = json.loads(schema.read_text())
    props = doc["components"]["schemas"]["RunPublic"]["properties"]
    props["renamed_name"] = props.pop("name")
    schema.write_text(json.dumps(doc))
    out = tmp_path / "b.ts"
    subprocess.run([str(WEB / "node_modules" / ".bin" / "openapi-typescript"), str(schema), "--output", str(out)],
                   cwd=WEB, check=True, capture_output=True, timeout=120)  # fmt: skip
    assert out.read_text() != COMMITTED.read_text() and "renamed_name" in out.read_text()


def test_the_named_aliases_compile_against_the_generated_file() -> None:
    why = npm_ready()
    if why:
        pytest.fail(why)
    res = subprocess.run(["npx", "tsc", "--noEmit"], cwd=WEB, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]

"""The web client's unit tests (Vitest, `npm test` in web/), run under pytest with the real schema.

The RunConfig JSON schema of this checkout is written to a file and handed to Vitest
(``APRIL_SCHEMA_JSON``), so the form builder is tested against the schema the server serves.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from april.config import RunConfig
from tests.web.conftest import WEB, npm_ready

# with the browser tests: both need the web toolchain that `make web` installs (`make test-fast` skips them)
pytestmark = pytest.mark.browser


def test_vitest_suite(tmp_path: Path) -> None:
    why = npm_ready()
    if why:
        pytest.fail(why)
    schema = tmp_path / "run_config_schema.json"
    schema.write_text(json.dumps(RunConfig.model_json_schema()))
    env = {**os.environ, "APRIL_SCHEMA_JSON": str(schema), "CI": "1", "NO_COLOR": "1"}
    res = subprocess.run(
        ["npm", "test", "--silent", "--", "--reporter=verbose"],
        cwd=WEB, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    out = res.stdout + res.stderr
    assert res.returncode == 0, f"vitest failed:\n{out[-6000:]}"
    assert "✓ test/schema_form.test.ts > the real RunConfig schema" in out, (
        f"the real-schema test did not run:\n{out[-3000:]}"
    )
    assert " failed" not in out.split("Test Files")[-1], out[-3000:]

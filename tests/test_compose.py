"""docker-compose.yml is valid (no Docker engine runs here: `docker-compose config` checks it)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(
    shutil.which("docker-compose") is None, reason="docker-compose not installed (scripts/setup-system.sh installs it)"
)
def test_compose_file_is_valid_and_wires_ray():
    env = {**os.environ, "APRIL_TOKEN": "test-token"}
    out = subprocess.run(
        ["docker-compose", "config"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert "ray start --head" in out.stdout.replace("'", "").replace(",", "") or "--head" in out.stdout
    assert "APRIL_EXECUTOR: ray" in out.stdout
    missing = subprocess.run(
        ["docker-compose", "config"],
        cwd=ROOT,
        env={k: v for k, v in os.environ.items() if k != "APRIL_TOKEN"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode != 0 and "APRIL_TOKEN" in missing.stderr

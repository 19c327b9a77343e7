"""docker-compose.yml: workers have no shared disk and reach the dashboard by its service name."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def test_no_worker_mounts_the_data_volume_and_workers_reach_the_dashboard_by_name() -> None:
    spec = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = spec["services"]
    # the dashboards own the data (the postgres profile's dashboard-pg its artifacts, postgres its
    # database); every other service is a Ray node and must reach them over HTTP, not a shared disk
    owners = {"dashboard", "dashboard-pg", "postgres"}
    assert {"ray-head", "ray-worker"} <= set(services) - owners
    for name, svc in services.items():
        if name not in owners:
            assert not svc.get("volumes"), (
                f"{name} mounts {svc.get('volumes')}: workers must not share a disk"
            )
    assert services["postgres"]["profiles"] == services["dashboard-pg"]["profiles"] == ["postgres"]
    env = services["dashboard"]["environment"]
    assert env["APRIL_PUBLIC_URL"] == "http://dashboard:8000" and env["APRIL_EXECUTOR"] == "ray"
    assert any(v.startswith("april-data:") for v in services["dashboard"]["volumes"])
    assert "--address=ray-head:6379" in services["ray-worker"]["command"]


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose not installed")
def test_docker_compose_accepts_the_file() -> None:
    out = subprocess.run(["docker-compose", "config"], cwd=ROOT, env={**os.environ, "APRIL_TOKEN": "t" * 20},
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr

"""docker-compose.yml is valid (no Docker engine runs here: `docker-compose config` checks it)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(
    shutil.which("docker-compose") is None,
    reason="docker-compose not installed (scripts/setup-system.sh installs it)",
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


@pytest.mark.skipif(
    shutil.which("docker-compose") is None,
    reason="docker-compose not installed (scripts/setup-system.sh installs it)",
)
def test_the_postgres_profile_runs_a_dashboard_on_postgres():
    """``--profile postgres``: a PostgreSQL service with its volume and healthcheck, and a dashboard
    whose database is that service, started once it is healthy; both only in that profile."""
    import yaml

    env = {**os.environ, "APRIL_TOKEN": "test-token"}
    out = subprocess.run(["docker-compose", "--profile", "postgres", "config"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    conf = yaml.safe_load(out.stdout)
    pg, dash = conf["services"]["postgres"], conf["services"]["dashboard-pg"]
    assert pg["image"].startswith("postgres:") and "pg_isready" in " ".join(pg["healthcheck"]["test"])
    assert any(str(v).startswith("april-pg:") or v.get("source") == "april-pg" for v in pg["volumes"]
               if isinstance(v, dict | str))  # fmt: skip
    url = dash["environment"]["APRIL_DATABASE_URL"]
    assert url.startswith("postgresql+psycopg://april:") and url.endswith("@postgres:5432/april")
    assert dash["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert dash["environment"]["APRIL_PUBLIC_URL"] == "http://dashboard-pg:8000"
    assert {"april-pg", "april-pg-artifacts"} <= set(conf["volumes"])
    # only with the profile (docker-compose 1.29's `config` lists every service, so the profile is read)
    assert pg["profiles"] == ["postgres"] and dash["profiles"] == ["postgres"]
    assert (
        "profiles" not in conf["services"]["dashboard"] and "profiles" not in conf["services"]["ray-worker"]
    )

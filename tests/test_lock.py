"""The install is locked: uv.lock agrees with pyproject's dependencies, the bootstrap file that
installs uv itself is the lock's, and the running environment is exactly what the lock pins."""

from __future__ import annotations

import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
UV = Path(sys.executable).parent / "uv"

pytestmark = pytest.mark.skipif(not UV.exists(), reason=f"{UV} missing: install with `make setup`")


def _uv(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(UV), *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_the_lock_agrees_with_pyproject():
    # `uv lock --check` re-resolves and fails if pyproject's requirements and uv.lock disagree
    out = _uv("lock", "--check")
    assert out.returncode == 0, out.stderr


def test_the_bootstrap_file_is_exported_from_the_lock():
    out = _uv(
        "export", "--frozen", "--only-group", "dev", "--no-emit-project", "--format", "requirements-txt"
    )
    assert out.returncode == 0, out.stderr
    body = lambda s: [ln for ln in s.splitlines() if not ln.startswith("#")]  # noqa: E731
    assert body(out.stdout) == body((ROOT / "scripts" / "uv-bootstrap.txt").read_text()), (
        "scripts/uv-bootstrap.txt is not the lock's uv: run `make lock`"
    )


def _locked_versions() -> dict[str, set[str]]:
    text = (ROOT / "uv.lock").read_text()
    out: dict[str, set[str]] = {}
    for name, version in re.findall(r'\[\[package\]\]\nname = "([^"]+)"\nversion = "([^"]+)"', text):
        out.setdefault(name, set()).add(version)
    return out  # a name can have one version per Python range (numpy, scipy)


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_every_installed_package_is_the_locked_version():
    locked = _locked_versions()
    wrong, extra = [], []
    for dist in metadata.distributions():
        name = _norm(dist.metadata["Name"])
        if name in ("april-lab", "pip"):  # the project itself; pip seeds the venv and bootstraps uv
            continue
        if name not in locked:
            extra.append(name)
        elif dist.version not in locked[name]:
            wrong.append(f"{name} {dist.version} (lock: {', '.join(sorted(locked[name]))})")
    assert not wrong, f"installed versions differ from uv.lock: {wrong}"
    assert not extra, f"installed but not in uv.lock: {extra}"

"""scripts/setup-system.sh, the one place the system packages are installed (issue 22): silent when
nothing is missing, one line naming what to install when it cannot install (not root)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "setup-system.sh"

pytestmark = pytest.mark.skipif(shutil.which("dpkg-query") is None, reason="not a Debian-like system")


def run(packages: str, *, as_nobody: bool = False, strict: bool = False) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "APRIL_SETUP_PACKAGES": packages, "APRIL_SETUP_STRICT": "1" if strict else "0"}
    argv = ["bash", str(SCRIPT)]
    if as_nobody and os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("setpriv is needed to run the script as another user")
        argv = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *argv]
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60)


def test_nothing_missing_is_silent() -> None:
    out = run("bash coreutils")  # installed wherever this script can run
    assert out.returncode == 0 and out.stdout == "" and out.stderr == ""


def test_a_user_who_cannot_install_gets_one_line_saying_what_to_install() -> None:
    out = run("bash april-no-such-package-1 april-no-such-package-2", as_nobody=True)
    assert out.returncode == 0, out.stderr
    lines = out.stderr.strip().splitlines()
    assert lines == [
        "setup-system: missing system packages; install them with: sudo apt-get install -y "
        "--no-install-recommends april-no-such-package-1 april-no-such-package-2"
    ]
    assert run("april-no-such-package-1", as_nobody=True, strict=True).returncode == 1


def test_make_and_ci_call_the_same_script() -> None:
    make = (ROOT / "Makefile").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "scripts/setup-system.sh" in make and "scripts/setup-system.sh" in ci
    assert "apt-get" not in ci, ".ci/run installs packages itself instead of through the script"

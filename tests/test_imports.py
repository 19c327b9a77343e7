"""Every module of ``april``, ``server`` and ``benchmarks`` imports on its own, in a fresh interpreter.

An import that works only because another module happened to be imported first (or a circle that a
function-level import used to hide, issue 25) fails here. One subprocess imports each module in
turn, after clearing ``sys.modules`` of the project's packages, so each import starts from nothing
of ours (third-party modules stay loaded: that keeps it fast). First, before anything else loads,
it checks the lazy imports the modules document: the command line and the server load neither
torch, MuJoCo, gpytorch nor viser.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("april", "server", "benchmarks", "april_client")
HEAVY = ("torch", "mujoco", "gpytorch", "viser", "ray")
# `april --help`, `april serve`, the client: no deep-learning stack
LIGHT_ENTRY_POINTS = ("april.cli", "server.main", "april_client")

SCRIPT = r"""
import importlib, json, sys, traceback
packages, heavy, light, modules = json.loads(sys.argv[1])

def clear():
    for name in list(sys.modules):
        if name.split(".")[0] in packages:
            del sys.modules[name]
    if "sqlmodel" in sys.modules:  # server.models' tables live in SQLModel's process-wide metadata
        from sqlmodel import SQLModel

        SQLModel.metadata.clear()
        SQLModel._sa_registry.dispose()

out = {"heavy": {}, "failed": {}}
for mod in light:
    clear()
    importlib.import_module(mod)
    out["heavy"][mod] = [h for h in heavy if h in sys.modules]
for mod in modules:
    clear()
    try:
        importlib.import_module(mod)
    except BaseException as e:  # noqa: BLE001 - every failure is reported by name
        out["failed"][mod] = "".join(traceback.format_exception_only(type(e), e)).strip()
print(json.dumps(out))
"""


def project_modules() -> list[str]:
    mods = []
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods.append(".".join(parts))
    return mods


def test_every_module_imports_fresh_and_entry_points_stay_light() -> None:
    modules = project_modules()
    assert len(modules) > 50  # the walk found the packages (not an empty pass)
    arg = json.dumps([PACKAGES, HEAVY, LIGHT_ENTRY_POINTS, modules])
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, arg], cwd=ROOT, capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["failed"] == {}, "modules that do not import on their own:\n" + "\n".join(
        f"  {m}: {why}" for m, why in out["failed"].items()
    )
    assert out["heavy"] == {m: [] for m in LIGHT_ENTRY_POINTS}, (
        f"an entry point loads the deep-learning stack at import: {out['heavy']}"
    )

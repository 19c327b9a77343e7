"""Execute the docs' notebooks against a scratch dashboard, as they are committed (and as the tests do).

    .venv/bin/python -m april_client.notebooks                 # docs/notebooks/*.py → executed .ipynb
    .venv/bin/python -m april_client.notebooks --check         # the .py and .ipynb hold the same cells

Each notebook's source is its jupytext-paired ``.py`` (percent format, the file a review reads); the
``.ipynb`` beside it is made from it and executed top to bottom by nbclient, its outputs made by the
real code against a real ``april serve`` over a throw-away database (a token set, two runs at once).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "docs" / "notebooks"
TOKEN = "notebook-scratch-token"


def paired(py: Path) -> Path:
    return py.with_suffix(".ipynb")


def cells(path: Path) -> list[tuple[str, str]]:
    """(cell type, source) of a notebook or its paired .py, as jupytext reads it."""
    import jupytext

    nb = jupytext.read(path)
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


@contextmanager
def scratch_server(folder: Path, concurrency: int = 2) -> Iterator[str]:
    """``april serve`` on a free loopback port over ``folder`` (database, artifacts); its URL."""
    import httpx

    from benchmarks.process import free_port

    port = free_port()
    env = {**os.environ, "APRIL_DATABASE_URL": f"sqlite:///{folder / 'experiments.db'}",
           "APRIL_ARTIFACTS_DIR": str(folder / "artifacts"), "APRIL_PORT": str(port), "APRIL_HOST": "127.0.0.1",
           "APRIL_VIEWER": "false", "APRIL_TOKEN": TOKEN, "APRIL_CONCURRENCY": str(concurrency),
           "APRIL_WEB_DIST": str(folder / "no-web"), "APRIL_POLL_S": "0.2"}  # fmt: skip
    april = Path(sys.executable).with_name("april")
    with (folder / "server.log").open("ab") as log:
        proc = subprocess.Popen([str(april), "serve"], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)  # fmt: skip
        url = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + 120
            while True:
                if proc.poll() is not None:
                    raise RuntimeError(
                        f"april serve exited with {proc.returncode}: {(folder / 'server.log').read_text()[-2000:]}"
                    )
                try:
                    if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("april serve did not answer in 120 s")
                time.sleep(0.3)
            yield url
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def execute(py: Path, url: str, token: str | None = TOKEN, timeout_s: int = 900) -> Any:
    """The notebook of ``py`` executed top to bottom against the dashboard at ``url`` (nbclient); the
    executed notebook (nbformat). A cell that raises raises here."""
    import jupytext
    from nbclient import NotebookClient

    nb = jupytext.read(py)
    env = {
        "APRIL_URL": url,
        "APRIL_TOKEN": token or "",
        "MPLBACKEND": "module://matplotlib_inline.backend_inline",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel inherits this process's environment
    try:
        NotebookClient(
            nb, timeout=timeout_s, kernel_name="python3", resources={"metadata": {"path": str(py.parent)}}
        ).execute()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


def write(nb: Any, path: Path) -> None:
    """The executed notebook, with the paired-formats metadata jupytext keeps in sync."""
    import jupytext

    jupytext.write(nb, path, fmt="ipynb")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="notebooks (stem, e.g. compare_omega); default all")
    ap.add_argument("--check", action="store_true", help="only check each .py and .ipynb hold the same cells")
    args = ap.parse_args(argv)
    sources = [NOTEBOOKS / f"{n}.py" for n in args.names] or sorted(NOTEBOOKS.glob("*.py"))
    if args.check:
        stale = [p.name for p in sources if not paired(p).exists() or cells(p) != cells(paired(p))]
        print("out of sync: " + ", ".join(stale) if stale else "in sync")
        return 1 if stale else 0
    for py in sources:
        folder = Path(tempfile.mkdtemp(prefix="april-notebook-"))
        t = time.perf_counter()
        try:
            with scratch_server(folder) as url:
                nb = execute(py, url)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        write(nb, paired(py))
        print(f"{paired(py).relative_to(ROOT)}: executed in {time.perf_counter() - t:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

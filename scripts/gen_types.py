"""Generate web/src/api_types.ts from the live OpenAPI schema of ``server.main`` (issue 25).

    .venv/bin/python scripts/gen_types.py            # rewrite web/src/api_types.ts (`make types`)
    .venv/bin/python scripts/gen_types.py --out F    # write F instead (the staleness test)
    .venv/bin/python scripts/gen_types.py --schema F # also keep the schema JSON in F

The app is built over a throw-away database (viewer and dispatcher off; neither changes a route),
its schema dumped to JSON and handed to ``openapi-typescript`` (web/node_modules, `npm ci`).
``web/src/types.ts`` names the shapes the page imports (``Run`` = ``RunPublic``, …).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WEB = ROOT / "web"
OUT = WEB / "src" / "api_types.ts"


def openapi_schema(folder: Path) -> dict:
    """The schema ``create_app`` serves at /api/openapi.json (its database in ``folder``)."""
    sys.path.insert(0, str(ROOT))
    from server.main import create_app
    from server.settings import Settings

    settings = Settings(
        database_url=f"sqlite:///{folder / 'schema.db'}", artifacts_dir=folder / "artifacts",
        viewer=False, dispatcher=False, web_dist=folder / "no-web",
    )  # fmt: skip
    return create_app(settings).openapi()


def generate(out: Path, schema_out: Path | None = None) -> None:
    tool = WEB / "node_modules" / ".bin" / "openapi-typescript"
    if not tool.exists():
        raise SystemExit(f"{tool} is missing: run `npm ci` in web/ (or `make web`)")
    with tempfile.TemporaryDirectory(prefix="april-openapi-") as tmp:
        folder = Path(tmp)
        schema = folder / "openapi.json"
        schema.write_text(json.dumps(openapi_schema(folder), indent=1, sort_keys=True) + "\n")
        if schema_out is not None:
            schema_out.write_text(schema.read_text())
        subprocess.run(
            [str(tool), str(schema), "--output", str(out)], cwd=WEB, check=True, capture_output=True
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="the TypeScript file to write")
    ap.add_argument("--schema", type=Path, default=None, help="also write the OpenAPI JSON here")
    args = ap.parse_args()
    generate(args.out.resolve(), args.schema)
    print(f"wrote {args.out}")  # noqa: T201


if __name__ == "__main__":
    main()

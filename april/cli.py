"""`april train | reproduce | bench | serve | config`: the command line, the one door above core and server.

Each command imports what it needs when it is called, so `april --help` is instant and the core
never imports the server (``april serve`` imports ``server`` only when run, as ``mlflow server``).
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from april.config import ConfigError, RunConfig, load_config, parse_override
from april.docs import config_markdown
from april.recipes import DESCRIPTIONS, RECIPES
from april.reproduce.rows import SEEDS

app = typer.Typer(
    help="APRiL Lab: Auto-Perceptive Reinforcement Learning, from the command line.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# name → "module:function"; each function takes (quick: bool) and returns the figures it wrote.
BENCHES: dict[str, str] = {
    "envs": "april.bench.envs:run",
    "gp": "april.bench.gp:run",
    "agent": "april.bench.agent:run",
    "claims": "april.bench.claims:run",
    "fresh": "april.bench.fresh:run",
    "perception": "april.bench.perception:run",
    "speed": "april.bench.speed:run",
    "server": "benchmarks.server:run",
    "load": "benchmarks.load:run",
    "viewer": "benchmarks.viewer:run",
    "web": "benchmarks.web:run",
}


# the registry's own list (april.recipes): the help names exactly the presets --preset accepts
PRESET_HELP = "A named recipe under the file and --set: " + "; ".join(
    f"{name} ({DESCRIPTIONS[name].rstrip('.')})" for name in RECIPES
)


def _fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(2)


def _config(config: Path | None, overrides: list[str] | None, preset: str | None = None) -> RunConfig:
    try:
        return load_config(config, overrides or [], preset=preset)
    except ConfigError as e:
        _fail(str(e))
        raise  # unreachable


@app.callback()
def _main(verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )


@app.command()
def train(
    config: Annotated[Path | None, typer.Option(help="RunConfig as JSON or TOML.")] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a field: --set perception.omega=0.5")
    ] = None,
    out: Annotated[Path, typer.Option(help="Run folder (metrics, checkpoints, evaluation).")] = Path("runs"),
    resume: Annotated[bool, typer.Option(help="Resume from the run folder's last checkpoint.")] = True,
    preset: Annotated[str | None, typer.Option(help=PRESET_HELP)] = None,
) -> None:
    """Train one APRiL run with a progress bar; write metrics, checkpoints and the evaluation."""
    cfg = _config(config, set_, preset)
    from april.metrics import ConsoleSink, FileSink, TeeSink
    from april.pipeline import run

    run_dir = out / f"{cfg.name}-seed{cfg.seed}"
    console, files = ConsoleSink(cfg.name), FileSink(run_dir)
    (run_dir / "config.json").write_text(cfg.model_dump_json(indent=2))
    try:
        final = run(cfg, TeeSink(console, files), run_dir, resume=resume)
    finally:
        console.close()
        files.close()
    typer.echo(json.dumps(final, indent=2))
    typer.echo(f"run folder: {run_dir}")


@app.command()
def reproduce(
    table: Annotated[
        int | None, typer.Option(help="2 (reach) or 3 (reach_obstacle); both if omitted.")
    ] = None,
    seeds: Annotated[
        int | None,
        typer.Option(
            min=1,
            max=20,
            help=f"Seeds per row (intervals need ≥ 2, a claim's verdict ≥ 5); default {SEEDS}, the atlas 5.",
        ),
    ] = None,
    atlas: Annotated[
        bool,
        typer.Option(
            help="The ω × (n − m) atlas instead of the tables (april.reproduce.atlas): results/atlas.*, groups "
            "atlas-reach and atlas-reach_obstacle; --quick: the 2-point smoke atlas.",
        ),
    ] = False,
    quick: Annotated[bool, typer.Option(help="A small budget for a smoke run.")] = False,
    db: Annotated[
        str | None,
        typer.Option(
            "--db",
            help="SQLite file (or SQLAlchemy URL) the runs also go to, made or migrated as the "
            "dashboard does; default: the dashboard's (APRIL_DATABASE_URL, else experiments.db at "
            "the repo root). Run folders go to APRIL_ARTIFACTS_DIR (default artifacts/).",
        ),
    ] = None,
    no_db: Annotated[
        bool, typer.Option("--no-db", help="Write only results/: no runs in the database.")
    ] = False,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="Override a field on every row (a variant; needs --tag): --set env.camera.extra_azimuths=[330]. "
            "The rows' own fields (env.name, input, perception.n/m/omega, seed, name) are refused.",
        ),
    ] = None,
    tag: Annotated[
        str | None,
        typer.Option(
            help="Name of the variant: writes results/table<N>_<tag>.*, group reproduce-table<N>-<tag>."
        ),
    ] = None,
    jobs: Annotated[
        int,
        typer.Option(
            min=1,
            max=64,
            help="Processes at once (at most one a core): seeds, each in a process of its own (the torch threads "
            "split between them); with one seed to run, the rows that train a policy of their own run beside "
            "its base run.",
        ),
    ] = 1,
    state: Annotated[
        Path | None,
        typer.Option(
            help="Keep each finished seed's figures in this folder; the same command with the same --state "
            "takes them instead of running those seeds again (a long table survives a stop).",
        ),
    ] = None,
) -> None:
    """Run the paper's Table 2 / Table 3 rows and write results/table{2,3}.{csv,md}.

    Each (row, seed) also becomes a run in the dashboard's database (group reproduce-table2 or
    reproduce-table3, -quick with --quick), so the Compare page shows the table beside the paper's.
    A variant (--set ... --tag NAME) runs the same rows with the overrides and writes beside them.
    """
    from april.reproduce import check_overrides, check_tag
    from april.reproduce import main as reproduce_main

    tables = [table] if table else [2, 3]
    if table not in (None, 2, 3):
        _fail(f"--table: must be 2 or 3, got {table}")
    if no_db and db is not None:
        _fail("--db and --no-db: give one of them")
    if set_ and not tag:
        _fail("--set changes every row: name the variant with --tag NAME (results/table<N>_NAME.*), so the "
              "paper's protocol in results/table<N>.* is not overwritten")  # fmt: skip
    try:
        extra = dict(parse_override(item) for item in set_ or [])
        if tag is not None:
            check_tag(tag)
        check_overrides(extra, tables, quick)  # every row, before anything runs
    except ConfigError as e:
        _fail(str(e))
    if atlas and (table is not None or set_ or tag):
        _fail("--atlas runs its own points: --table, --set and --tag are for the tables")
    store = reproduce_store(db, no_db)
    factory = None
    if store is not None and jobs > 1:  # each seed's process opens the same database itself
        from functools import partial

        from server.reproduce_store import ReproduceStore

        factory = partial(ReproduceStore, store.database_url, store.artifacts_dir)
    try:
        if atlas:
            from april.reproduce import atlas as atlas_mod

            atlas_mod.main(quick=quick, seeds=seeds or atlas_mod.SEEDS, jobs=jobs, state_dir=state, store=store,
                           store_factory=factory)  # fmt: skip
            return
        reproduce_main(
            tables=tables, seeds=seeds or SEEDS, quick=quick, store=store, extra=extra, tag=tag or "", jobs=jobs,
            state_dir=state, store_factory=factory,
        )  # fmt: skip
    finally:
        if store is not None:
            store.close()


def reproduce_store(db: str | None, no_db: bool) -> Any:
    """``april reproduce``'s store: None for ``--no-db``, else the database (server.reproduce_store)."""
    if no_db:
        return None
    from server.reproduce_store import ReproduceStore

    store = ReproduceStore(db)
    typer.echo(f"runs also go to {store.database_url} (run folders in {store.artifacts_dir})", err=True)
    return store


@app.command()
def bench(
    name: Annotated[str, typer.Argument(help=f"One of: {', '.join(BENCHES)}.")],
    quick: Annotated[bool, typer.Option(help="Smaller sizes (smoke test of the benchmark itself).")] = False,
    seeds: Annotated[
        int | None, typer.Option(min=1, max=20, help="speed: seeds of Table 2 per recipe.")
    ] = None,
    device: Annotated[str | None, typer.Option(help="speed: auto, cpu or cuda.")] = None,
    table3: Annotated[bool, typer.Option(help="speed: also time Table 3's seed on the new recipe.")] = False,
    only: Annotated[
        str | None,
        typer.Option(
            help="speed: re-measure only these parts (quick, table3; comma-separated), the rest kept."
        ),
    ] = None,
    signed_tuning: Annotated[
        bool,
        typer.Option(
            help="agent: tune the signed and clamped advantage alike on validation, then test both."
        ),
    ] = False,
) -> None:
    """Run a benchmark; print its table and write results/NAME.json and results/NAME.md."""
    if name not in BENCHES:
        _fail(f"bench: unknown benchmark {name!r}; allowed: {', '.join(BENCHES)}")
    module, func = BENCHES[name].split(":")
    fn = getattr(importlib.import_module(module), func)
    given = {"seeds": seeds, "device": device, "table3": table3 or None, "only": only,
             "signed_tuning": signed_tuning or None}  # fmt: skip
    takes = inspect.signature(fn).parameters
    extra = {k: v for k, v in given.items() if v is not None}
    refused = [k for k in extra if k not in takes]
    if refused:
        owner = "agent" if refused[0] == "signed_tuning" else "speed"
        _fail(f"bench {name}: --{refused[0].replace('_', '-')} is for `april bench {owner}` only")
    if device is not None and device not in ("auto", "cpu", "cuda"):
        _fail(f"--device: one of auto, cpu, cuda; got {device!r}")
    try:
        fn(quick=quick, **extra)
    except ValueError as e:  # e.g. --device cuda on a machine without a GPU
        _fail(str(e))


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Bind address (default 127.0.0.1).")] = None,
    port: Annotated[int | None, typer.Option(help="HTTP port (default 8000).")] = None,
) -> None:
    """Start the dashboard: API, job dispatcher and 3-D viewer; print their URLs."""
    from server.main import serve as serve_main

    serve_main(host=host, port=port)


# --- april runs ls / show / export: the dashboard's runs over its HTTP API (april_client) ----------
runs_app = typer.Typer(
    help="Runs of a dashboard (APRIL_URL, APRIL_TOKEN), over its HTTP API.", no_args_is_help=True
)
app.add_typer(runs_app, name="runs")

UrlOpt = Annotated[
    str | None, typer.Option(help="The dashboard (default $APRIL_URL, else http://127.0.0.1:8000).")
]
TokenOpt = Annotated[str | None, typer.Option(help="Its API token (default $APRIL_TOKEN).")]
GroupOpt = Annotated[str | None, typer.Option(help="Only this group.")]
StatusOpt = Annotated[list[str] | None, typer.Option("--status", help="Only these states (repeatable).")]
WhereOpt = Annotated[
    list[str] | None, typer.Option("--where", help="A config field's value, e.g. a2c.lr=0.001 (repeatable).")
]


def _runs_frame(url: str | None, token: str | None, group: str | None, status: list[str] | None,
                where: list[str] | None, limit: int | None) -> Any:  # fmt: skip
    """The runs as april_client's frame; a refused request or an unreachable dashboard is an error line."""
    from april_client import Client, ClientError

    try:
        filters = dict(parse_override(w) for w in where or [])
        with Client(url, token) as client:
            return client.runs(group=group, status=status or None, where=filters, limit=limit)
    except (ClientError, ConfigError) as e:
        _fail(str(e))


@runs_app.command("ls")
def runs_ls(
    group: GroupOpt = None, status: StatusOpt = None, where: WhereOpt = None,
    limit: Annotated[int, typer.Option(help="At most this many, newest first.")] = 50,
    url: UrlOpt = None, token: TokenOpt = None,
) -> None:  # fmt: skip
    """The runs as the Runs page lists them (newest first)."""
    from april_client.frames import PAGE_COLUMNS

    frame = _runs_frame(url, token, group, status, where, limit)
    if frame.empty:
        typer.echo("no runs match")
        return
    typer.echo(frame[PAGE_COLUMNS].to_string(index=False, na_rep="–"))


@runs_app.command("show")
def runs_show(
    run_id: Annotated[int, typer.Argument(help="The run's id.")], url: UrlOpt = None, token: TokenOpt = None
) -> None:
    """One run: its record, final metrics and config, a field a line."""
    from april_client import Client, ClientError

    try:
        with Client(url, token) as client:
            frame = client.runs_by_id([run_id])
    except ClientError as e:
        _fail(str(e))
    row = frame.iloc[0]
    width = max(len(str(c)) for c in frame.columns)
    for col in frame.columns:
        value = row[col]
        blank = value is None or (not isinstance(value, list) and str(value) in ("nan", "NaT", "<NA>"))
        typer.echo(f"{col:<{width}}  {'–' if blank else value}")


@runs_app.command("export")
def runs_export(
    output: Annotated[Path, typer.Argument(help="The file to write (csv: '-' for stdout).")],
    format: Annotated[str, typer.Option("--format", help="csv or parquet.")] = "csv",
    group: GroupOpt = None, status: StatusOpt = None, where: WhereOpt = None,
    limit: Annotated[int | None, typer.Option(help="At most this many (default: every match).")] = None,
    url: UrlOpt = None, token: TokenOpt = None,
) -> None:  # fmt: skip
    """Every matching run as one row of a CSV or parquet file: the columns of april_client's runs()
    (list-valued config fields as JSON text); parquet keeps the types (ints, floats, UTC times)."""
    if format not in ("csv", "parquet"):
        _fail(f"--format {format!r}: use csv or parquet")
    if format == "parquet" and str(output) == "-":
        _fail("--format parquet needs a file, not '-'")
    from april_client.frames import exportable

    frame = exportable(_runs_frame(url, token, group, status, where, limit))
    if format == "parquet":
        frame.to_parquet(output, index=False)
    else:
        frame.to_csv(sys.stdout if str(output) == "-" else output, index=False)
    if str(output) != "-":
        typer.echo(f"{len(frame)} runs → {output}", err=True)


@app.command("config")
def config_cmd(
    markdown: Annotated[bool, typer.Option(help="Print every field with its default as markdown.")] = False,
    config: Annotated[Path | None, typer.Option(help="Validate this file and print it resolved.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a field.")] = None,
    preset: Annotated[str | None, typer.Option(help=PRESET_HELP)] = None,
) -> None:
    """Print the resolved RunConfig (defaults + preset + file + --set), or the field reference."""
    if markdown:
        typer.echo(config_markdown())
        return
    typer.echo(_config(config, set_, preset).model_dump_json(indent=2))


def main() -> None:  # pragma: no cover - console entry
    sys.exit(app())

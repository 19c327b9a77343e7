"""The summary at the top of ``docs/results.md``, made from the results files (never typed by hand).

``python -m april.results_summary`` rewrites the block between :data:`BEGIN` and :data:`END` in
``docs/results.md`` from ``results/table2.json``, ``results/table3.json``, ``results/atlas.json``
and ``results/fresh.json``; ``tests/test_results.py`` fails when the block differs from what the
files say, so a re-made table cannot leave the page behind. A table made on the test split
(``meta.split`` = ``test``, issue 21) gives one line per claim of its ``claims`` list (paper | ours
[95% interval] | verdict) and one per row; a file from before the split is named as such, with its
date and seeds, and gives no verdicts. The atlas's claims (not in the paper) follow the tables', and
the fresh-reset check gives one line per policy (fresh resets beside the test ones).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from april.results import RESULTS_DIR
from april.stats import CLAIM_METHOD, MIN_CLAIM_SEEDS, format_interval

BEGIN = "<!-- summary:begin (python -m april.results_summary; do not edit by hand) -->"
END = "<!-- summary:end -->"
DOC = Path(__file__).resolve().parents[1] / "docs" / "results.md"
TABLES = ((2, "reach"), (3, "reach_obstacle"))
OLD_METHOD = "crossed bootstrap (before issue 34)"  # a claim from a file with no `method`


def _row_label(r: dict[str, Any]) -> str:
    if r["input"] == "gt":
        return "gt"
    matched = r["input"] == "perceived" and r["m"] == r["n"] and r.get("budget") == "latent"
    return f"{r['input']} ({r['n']},{r['m']}) ω={r['omega']}" + (" [latent budget]" if matched else "")


def _load(results_dir: Path, table: int) -> dict[str, Any] | None:
    path = results_dir / f"table{table}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _ours(c: dict[str, Any]) -> str:
    """A claim's "ours" cell: both means; A − B [95% interval], P(A better)."""
    return (
        f"{c['a_mean']:.2f}, {c['b_mean']:.2f}; "
        f"{format_interval(c['diff'], c['ci_low'], c['ci_high'])}, {c['p_improve']:.2f}"
    )


def _atlas_env(claim: str) -> str:
    """The env an atlas claim was judged on, from the claims it can be (:data:`ATLAS_CLAIMS`)."""
    from april.reproduce.report import claim_text
    from april.reproduce.rows import ATLAS_CLAIMS, table_rows

    for table, pairs in ATLAS_CLAIMS.items():
        if any(claim_text(a, b) == claim for a, b in pairs):
            return table_rows(table)[0].env
    return "?"


def _atlas(out: Path) -> tuple[list[str], list[str]]:
    """The atlas's claims (``results/atlas.json``, not a ``--quick`` one) as lines of the claims table,
    and its line of the notes."""
    path = out / "atlas.json"
    if not path.exists():
        return [], []
    data = json.loads(path.read_text())
    meta = data.get("meta", {})
    first, count = meta["test_seeds"]["first"], meta["test_seeds"]["count"]
    note = (
        f"- Atlas (ω × (n − m), not in the paper): [atlas](../results/atlas.md), `{meta.get('command', '')}`, "
        f"{meta.get('date', '')[:10]}, {len(data['points'])} points × {data['seeds']} seeds on the test resets "
        f"{first}-{first + count - 1}."
    )
    lines = []
    for c in data["claims"]:
        lines.append(
            f"| atlas ({_atlas_env(c['claim'])}): {c['claim']} | – | {_ours(c)} | {c.get('method', OLD_METHOD)} | "
            f"**{c['verdict']}** | [atlas](../results/atlas.md) |"
        )
    return lines, [note]


def _fresh(out: Path) -> list[str]:
    """The fresh-reset check (``results/fresh.json``): a line per policy, fresh resets beside the test ones."""
    path = out / "fresh.json"
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    by = {(r["policy"], r["resets"]): r for r in data["rows"]}
    fresh = next(r for r in data["rows"] if r["resets"] == "fresh")
    lines = [
        f"Fresh resets ([fresh](../results/fresh.md), `{data['meta'].get('command', '')}`, "
        f"{data['meta'].get('date', '')[:10]}, {len(data['seeds'])} seeds): Table 2's s̄ policy on "
        f"{fresh['episodes']} resets in no split beside the test resets.",
        "",
        "| policy | fresh [95% interval] | success | test [95% interval] | success |",
        "|---|---|---|---|---|",
    ]
    for policy in dict.fromkeys(r["policy"] for r in data["rows"]):
        f, t = by[(policy, "fresh")], by[(policy, "test")]
        lines.append(
            f"| {policy} | {format_interval(f['mean_len'], f['ci_low'], f['ci_high'])} | {f['success']:.2f} | "
            f"{format_interval(t['mean_len'], t['ci_low'], t['ci_high'])} | {t['success']:.2f} |"
        )
    if data.get("claims"):
        lines += [
            "",
            "| claim | diff A − B [95% interval, paired t over seeds] | verdict | seeds |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {c['claim']} | {format_interval(c['diff'], c['ci_low'], c['ci_high'])} | {c['verdict']} | {c['seeds']} |"
            for c in data["claims"]
        ]
    return [*lines, ""]


def summary(results_dir: Path | None = None) -> str:
    """The block's markdown: claims, then rows, per table (module doc)."""
    out = Path(results_dir or RESULTS_DIR)
    claims_md = [
        "| claim | paper | ours: A, B; diff A − B [95% interval], P(A better) | interval | verdict | file |",
        "|---|---|---|---|---|---|",
    ]
    rows_md = [
        "| table | row | paper | ours [95% interval] | std | success | seeds | sim episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    notes: list[str] = []
    for table, env in TABLES:
        data = _load(out, table)
        link = f"[table{table}](../results/table{table}.md)"
        if data is None:
            old = out / "archive" / f"table{table}.md"
            notes.append(
                f"- Table {table} ({env}): not made on the test split yet (`april reproduce --table {table}`)"
                + (
                    f"; the file made before the split is a record in [archive](../results/archive/table{table}.md)"
                    if old.exists()
                    else ""
                )
                + ", so its claims are not judged here."
            )
            continue
        meta = data.get("meta", {})
        if meta.get("split") != "test" or "claims" not in data:
            notes.append(
                f"- Table {table} ({env}): {link} was made on {meta.get('date', '?')[:10]} with "
                f"{data.get('seeds', '?')} seeds **before the test split existed** (defaults were tuned on "
                "its resets, no intervals): not re-made yet, so its claims are not judged here."
            )
            continue
        for c in data["claims"]:
            paper = f"{c['paper'][0]:.2f} < {c['paper'][1]:.2f}"
            method = c.get("method", OLD_METHOD)
            claims_md.append(
                f"| T{table}: {c['claim']} | {paper} | {_ours(c)} | {method} | **{c['verdict']}** | {link} |"
            )
        for r in data["rows"]:
            std = "" if r.get("std_len") is None else f"{r['std_len']:.2f}"
            rows_md.append(
                f"| {table} | {_row_label(r)} | {r['paper']:.2f} | "
                f"{format_interval(r['mean_len'], r['ci_low'], r['ci_high'])} | {std} | "
                f"{r['success']:.2f} | {r['seeds']} | {r['sim_episodes']:.0f} |"
            )
        first, count = meta["test_seeds"]["first"], meta["test_seeds"]["count"]
        notes.append(
            f"- Table {table} ({env}): {link}, `{meta.get('command', '')}`, {meta.get('date', '')[:10]}, "
            f"{data['seeds']} seeds on the test resets {first}-{first + count - 1}."
        )
    parts = [
        'Average episode length (lower is better; 50 on failure). A claim "A < B" is judged on the paired '
        f"difference A − B with the seed as the unit (`april.stats`: {CLAIM_METHOD}): **holds** when its 95% "
        "interval lies below 0, **reversed** above 0, **not resolved** when it spans 0, **too few seeds** "
        f"under {MIN_CLAIM_SEEDS} seeds. A file judged before that rule names its interval "
        f"({OLD_METHOD!r}); the appendix compares both on the same data.",
        "",
    ]
    atlas_claims, atlas_note = _atlas(out)
    claims_md += atlas_claims
    if len(claims_md) > 2:
        parts += [*claims_md, "", *rows_md, ""]
    parts += _fresh(out)
    parts += [*notes, *atlas_note]
    return "\n".join(parts)


def render(doc: str, block: str) -> str:
    """``doc`` with the text between :data:`BEGIN` and :data:`END` replaced by ``block``."""
    if BEGIN not in doc or END not in doc:
        raise ValueError(f"docs/results.md: the markers {BEGIN!r} … {END!r} are missing")
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    DOC.write_text(render(DOC.read_text(), summary()))
    sys.stdout.write(f"wrote the summary block of {DOC}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The paper's table rows as launchable presets, and the published number per row.

The rows and their budgets come from :mod:`april.reproduce` (``ROWS``, ``row_config``), the one
place they are written down, so a preset launched from the dashboard trains exactly what
``april reproduce`` trains for that row. Departure: ``april reproduce`` trains the s̄ policy once
and re-evaluates it for the ``gt`` row; a dashboard preset is one independent run per row, so the
``gt`` row is a plain ``input=gt`` run. A row's key is (env, RL input, n, m, ω) with n, m, ω None
for ground-truth input, the key :mod:`server.compare` groups runs by.
"""

from __future__ import annotations

from typing import Literal

from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, Field, ValidationError

from april.config import RunConfig, _merge, _set_path, load_config
from april.recipes import DESCRIPTIONS, RECIPES, recipe
from april.reproduce import ROWS, Row, row_config

RowKey = tuple[str, str, int | None, int | None, float | None]


class Preset(BaseModel):
    """A launchable config: a paper row (``kind`` ``table_row``, with its table and the paper's
    number) or a named recipe of :mod:`april.recipes` laid under the defaults (``kind`` ``recipe``)."""

    id: str
    kind: Literal["table_row", "recipe"] = "table_row"
    table: int | None = None
    label: str
    description: str = ""
    paper_avg_len: float | None = None
    config: RunConfig


RecipeName = Literal[tuple(RECIPES)]  # type: ignore[valid-type]  # a Literal built at import from the recipes


class RunRequest(RunConfig):
    """``POST /api/runs`` and ``POST /api/estimate``: a RunConfig, optionally with ``preset``, a named
    recipe (:mod:`april.recipes`) laid under the fields given (``{"preset": "quick", "seed": 3}``)."""

    preset: RecipeName | None = Field(  # type: ignore[valid-type]  # RecipeName: a Literal built at import
        None, description=f"A named recipe laid under the fields given: {', '.join(RECIPES)}."
    )

    def resolve(self) -> RunConfig:
        """The RunConfig: the recipe, then the fields set in the request, validated once (422 at the
        field when the two together are refused)."""
        given = self.model_dump(mode="json", exclude_unset=True)
        given.pop("preset", None)
        if self.preset is None:
            return RunConfig.model_validate(given)
        tree: dict = {}
        for key, value in recipe(self.preset).items():
            _set_path(tree, key, value)
        try:
            return RunConfig.model_validate(_merge(tree, given))
        except ValidationError as e:
            errors = [{**err, "loc": ("body", *err["loc"])} for err in e.errors(include_url=False)]
            raise RequestValidationError(errors) from None


def recipe_presets() -> list[Preset]:
    """Every named recipe of :mod:`april.recipes`, laid under the defaults."""
    return [
        Preset(
            id=name,
            kind="recipe",
            label=f"Recipe {name}",
            description=DESCRIPTIONS.get(name, ""),
            config=load_config(preset=name),
        )  # fmt: skip
        for name in RECIPES
    ]


def row_key(env: str, input: str, n: int | None, m: int | None, omega: float | None) -> RowKey:
    """The comparison key; perception fields are dropped for ground-truth input."""
    if input == "gt":
        return (env, input, None, None, None)
    return (env, input, n, m, None if omega is None else round(float(omega), 6))


PAPER: dict[RowKey, tuple[int, float]] = {
    row_key(r.env, r.input, r.n, r.m, r.omega): (r.table, r.paper) for r in ROWS
}


def preset_config(row: Row, seed: int = 0) -> RunConfig:
    """The RunConfig of one row as its own dashboard run (group ``table<N>``)."""
    tree = row_config(row, seed, quick=False).model_dump(mode="json")
    tree.update(name=f"t{row.table} {row.env} {row.label}", group=f"table{row.table}", input=row.input)
    return RunConfig.model_validate(tree)


def presets() -> list[Preset]:
    """Every row of Tables 2 and 3."""
    return [
        Preset(
            id=f"table{r.table}-row{i + 1}",
            kind="table_row",
            table=r.table,
            label=f"Table {r.table}: {r.env}, {r.label}",
            paper_avg_len=r.paper,
            config=preset_config(r),
        )  # fmt: skip
        for i, r in enumerate(ROWS)
    ]


def table_presets(name: str) -> list[Preset]:
    """The rows of ``table2`` or ``table3``."""
    tables = {"table2": 2, "table3": 3}
    if name not in tables:
        raise ValueError(f"preset {name!r}: unknown; use one of {', '.join(tables)}")
    return [p for p in presets() if p.table == tables[name]]

"""Hypothesis-generated configs over real HTTP: each is stored (and reads back as a valid config that
JSON round-trips) or refused with 422 naming the field, never a 5xx or a traceback."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from april.config import RunConfig
from tests.support.server import Live


def _leaf_paths() -> list[str]:
    """Every dotted leaf field of RunConfig (from its defaults)."""
    out: list[str] = []

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out.append(prefix)

    walk("", RunConfig().model_dump(mode="json"))
    return out


PATHS = _leaf_paths()
VALUES = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 1e-9, 1e308, 2**63, "", "reach", "gt", "perceived", None, True, [], {}]),
    st.text(max_size=30),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
)
CONFIGS = st.dictionaries(st.sampled_from(PATHS + ["nope", "a2c.nope"]), VALUES, max_size=4)


def _tree(flat: dict[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for path, value in flat.items():
        node = tree
        *heads, last = path.split(".")
        for k in heads:
            node = node.setdefault(k, {})
        node[last] = value
    return tree


@pytest.mark.timeout(300)
def test_fuzzed_configs_are_stored_or_refused_at_the_field(live: Live) -> None:
    outcomes = {"stored": 0, "refused": 0}

    @given(flat=CONFIGS)
    @settings(max_examples=150, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))  # fmt: skip
    def one(flat: dict[str, Any]) -> None:
        raw = json.dumps(_tree(flat))  # Python's json writes NaN/Infinity, as a careless client would
        r = live.client.post("/api/runs", content=raw, headers={"Content-Type": "application/json"})
        assert r.status_code in (201, 422), (raw, r.status_code, r.text[:500])
        assert "Traceback" not in r.text
        if r.status_code == 422:
            outcomes["refused"] += 1
            detail = r.json()["detail"]
            assert isinstance(detail, list) and detail, r.text
            assert all(d["field"] and d["reason"] for d in detail), r.text
            return
        outcomes["stored"] += 1
        stored = live.client.get(f"/api/runs/{r.json()['id']}").json()["config"]
        again = RunConfig.model_validate(stored)  # what the worker will read back
        assert json.loads(again.model_dump_json()) == stored
        for path in flat:
            if path in PATHS:
                value = stored
                for k in path.split("."):
                    value = value[k]
                assert not (isinstance(value, float) and not math.isfinite(value)), (path, value)

    one()
    assert outcomes["stored"] > 0 and outcomes["refused"] > 0, outcomes

"""Hypothesis-generated configs over real HTTP: each is stored (and reads back as a valid config that
JSON round-trips) or refused with 422 naming the field, never a 5xx or a traceback."""

from __future__ import annotations

import json
import math
from pathlib import Path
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


# --- valid configs train: fuzzed values inside each field's own schema bounds, on a tiny budget ---------
SCHEMA = RunConfig.model_json_schema()
# Fields whose size sets the cost of a run: fuzzed within these caps (not past the schema's bounds).
CAPS = {"budget.imagined_per_iter": 32, "budget.updates_per_iter": 4, "budget.eval_episodes": 3,
        "budget.sim_per_iter": 2, "budget.max_sim_episodes": 4, "env.max_steps": 60, "a2c.hidden": 64,
        "a2c.batch_size": 128, "a2c.warmup_iters": 200, "perception.hidden": 64, "perception.batch_size": 64,
        "perception.n": 16, "perception.m": 16, "perception.kernel": 5, "replay.capacity": 20_000,
        "gp.fit_points": 400, "gp.max_points": 2000, "her.k": 8, "explore.goal_resamples": 4}  # fmt: skip
# Fields the budget fixes (one iteration, a few episodes), or that name the machine or the run.
FIXED = {"budget.iterations", "budget.checkpoint_every", "budget.eval_every", "budget.eval_every_episodes",
         "budget.record_frames", "explore.episodes", "explore.perception_episodes", "gp.train_iters",
         "perception.epochs", "perception.finetune_every", "perception.finetune_epochs", "env.image_size",
         "threads", "device", "name", "group"}  # fmt: skip
TINY_TRAIN = {"budget": {"iterations": 1, "imagined_per_iter": 16, "updates_per_iter": 2, "eval_episodes": 2,
                         "checkpoint_every": 1, "eval_every": 0, "record_frames": 0},
              "explore": {"episodes": 2, "perception_episodes": 1}, "gp": {"train_iters": 5},
              "perception": {"epochs": 1}, "threads": 1, "device": "cpu"}  # fmt: skip


def _resolve(node: dict[str, Any]) -> dict[str, Any]:
    if "$ref" in node:
        return {
            **SCHEMA["$defs"][node["$ref"].split("/")[-1]],
            **{k: v for k, v in node.items() if k != "$ref"},
        }
    return node


def _field_strategy(path: str, node: dict[str, Any]) -> st.SearchStrategy[Any] | None:
    """Values of one leaf inside its schema's bounds (enums, consts, bounded numbers, booleans)."""
    node = _resolve(node)
    default = node.get("default")
    if "enum" in node:
        return st.sampled_from(node["enum"])
    if "const" in node:
        return st.just(node["const"])
    kind = node.get("type")
    if kind == "boolean":
        return st.booleans()
    if kind == "integer":
        lo = node.get("minimum", node.get("exclusiveMinimum", -1) + 1 if "exclusiveMinimum" in node else 0)
        hi = node.get("maximum", node.get("exclusiveMaximum", 1) - 1 if "exclusiveMaximum" in node else None)
        cap = CAPS.get(path, max(2 * abs(int(default or 0)), 4))
        return st.integers(min_value=lo, max_value=max(lo, min(hi if hi is not None else cap, cap)))
    if kind == "number":
        d = float(default or 0.0)
        lo = node.get("minimum", node.get("exclusiveMinimum", min(0.0, 2 * d)))
        hi = node.get("maximum", node.get("exclusiveMaximum", max(1.0, 4 * abs(d))))
        return st.floats(min_value=float(lo), max_value=float(hi), allow_nan=False, allow_infinity=False)
    return None  # lists, unions with null: left at their defaults here


def _trainable_fields() -> dict[str, st.SearchStrategy[Any]]:
    out: dict[str, st.SearchStrategy[Any]] = {}

    def walk(prefix: str, props: dict[str, Any]) -> None:
        for k, node in props.items():
            path = f"{prefix}.{k}" if prefix else k
            sub = _resolve(node)
            if "properties" in sub:
                if k != "resources":  # the machine's, not the run's
                    walk(path, sub["properties"])
            elif path not in FIXED and (s := _field_strategy(path, node)) is not None:
                out[path] = s

    walk("", SCHEMA["properties"])
    return out


TRAINABLE = _trainable_fields()


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = {**base}
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


@pytest.mark.timeout(900)
def test_valid_fuzzed_configs_train_one_tiny_iteration_and_invalid_ones_name_the_field(
    live: Live, tmp_path: Path
) -> None:
    """Up to 4 fields drawn from every leaf's own bounds on a one-iteration budget: a config the API
    stores trains one iteration through the real core (april.pipeline.run, in this process) to final
    metrics; one it refuses (cross-field rules, e.g. m > n) is a 422 naming the field, never a 5xx."""
    from april.metrics import FINAL_LEN, MemorySink
    from april.pipeline import CHECKPOINT
    from april.pipeline import run as core_run

    assert {"a2c.gamma", "input", "env.name", "perception.m", "her.k", "use_gp"} <= set(TRAINABLE)
    outcomes: dict[str, list[Any]] = {"trained": [], "refused": []}
    fields = st.dictionaries(st.sampled_from(sorted(TRAINABLE)), st.none(), min_size=1, max_size=4)
    # A cross-field rule broken on top of the drawn fields in some examples (n drawn, m above it; fine-tuning
    # with no simulator episodes): without it whether any example met a rule hung on the field count.
    broken_rules = st.one_of(
        st.integers(1, 15).flatmap(lambda n: st.integers(n + 1, 16).map(lambda m: {"perception.n": n, "perception.m": m})),
        st.just({"input": "perceived", "perception.finetune": True, "budget.sim_per_iter": 0}),
    )  # fmt: skip

    @given(data=st.data())
    @settings(max_examples=10, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))  # fmt: skip
    def one(data: st.DataObject) -> None:
        flat = {path: data.draw(TRAINABLE[path], label=path) for path in data.draw(fields, label="fields")}
        broken = data.draw(st.one_of(st.none(), broken_rules), label="broken rule")
        flat.update(broken or {})
        body = _merge(TINY_TRAIN, _tree(flat))
        r = live.client.post("/api/runs", json={**body, "name": "fuzzed"})
        assert r.status_code in (201, 422), (flat, r.status_code, r.text[:500])
        assert "Traceback" not in r.text
        if r.status_code == 422:
            detail = r.json()["detail"]
            assert detail and all(d["field"] and d["reason"] for d in detail), r.text
            outcomes["refused"].append((flat, [d["field"] for d in detail]))
            if broken:  # the broken rule's own field is named (the drawn fields may add their own)
                assert {"perception.m", "perception.finetune"} & {d["field"] for d in detail}, (flat, detail)
            return
        assert not broken, (flat, "stored a config that breaks a cross-field rule")
        cfg = RunConfig.model_validate(live.client.get(f"/api/runs/{r.json()['id']}").json()["config"])
        for path, value in flat.items():  # stored as sent
            got: Any = cfg.model_dump(mode="json")
            for k in path.split("."):
                got = got[k]
            assert got == value or (isinstance(value, float) and math.isclose(got, value)), (path, got, value)
        run_dir = tmp_path / f"run-{r.json()['id']}"
        sink = MemorySink()
        final = core_run(cfg, sink, run_dir)
        assert FINAL_LEN in final and math.isfinite(final[FINAL_LEN]), (flat, final)
        assert (run_dir / CHECKPOINT).is_file() and sink.metrics and sink.episodes, flat
        outcomes["trained"].append(flat)

    one()
    print(f"fuzzed: {len(outcomes['trained'])} trained, refused at {[f for _, f in outcomes['refused']]}")  # noqa: T201
    assert len(outcomes["trained"]) >= 3 and outcomes["refused"], outcomes

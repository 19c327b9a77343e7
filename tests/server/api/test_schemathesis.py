"""An OpenAPI-driven fuzzer over the live schema (schemathesis): no 5xx, and every response in the
status codes, content types and shapes the schema documents. Bounded: a few examples per operation,
dispatcher off (queued runs never execute), the never-ending SSE streams left out."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the `test` extra")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis.errors import Unsatisfiable  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from server.settings import Settings  # noqa: E402
from tests.support.server import Live, ThreadServer, free_port  # noqa: E402

pytestmark = pytest.mark.timeout(900)

EXAMPLES = 30  # per operation and per mode (valid and invalid inputs), as issue 23's fuzzing
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("fuzz")
    settings = Settings(database_url=f"sqlite:///{tmp / 'experiments.db'}", artifacts_dir=tmp / "artifacts",
                        port=free_port(), viewer=False, dispatcher=False, web_dist=tmp / "no-web")  # fmt: skip
    with ThreadServer(settings) as lv:
        lv.client.post("/api/runs", json={"name": "seed run"})  # something for ids 1.. to find
        yield lv


def _operations(live: Live) -> list[Any]:
    schema = schemathesis.openapi.from_url(f"{live.url}/api/openapi.json")
    ops = [result.ok() for result in schema.get_all_operations()]
    return [op for op in ops if not op.path.endswith("/events")]  # SSE: a stream never ends


def test_no_server_error_and_no_schema_violation(fuzz_server: Live) -> None:
    ops = _operations(fuzz_server)
    assert len(ops) >= 20, [op.label for op in ops]
    failures: dict[str, str] = {}
    for op, mode in [(op, mode) for op in ops for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)]:

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
                  derandomize=True, database=None)  # fmt: skip
        def fuzz(case: Any) -> None:
            case.call_and_validate(checks=CHECKS, timeout=30)

        try:
            fuzz()
        except Unsatisfiable:  # an operation without parameters has no invalid input to send
            assert mode == GenerationMode.NEGATIVE and not op.path_parameters and not op.query, op.label
        except BaseException as e:  # every operation is fuzzed; the failures are listed together
            if isinstance(e, KeyboardInterrupt):
                raise
            failures[f"{op.label} ({mode.value})"] = f"{type(e).__name__}: {e}"[:1500]
    assert not failures, "\n\n".join(f"{k}:\n{v}" for k, v in failures.items())
    assert fuzz_server.client.get("/api/health").status_code == 200

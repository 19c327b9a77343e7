"""An OpenAPI-driven fuzzer over the live schema (schemathesis) with every check it has: no 5xx;
every response in the status codes, content types, headers and shapes the schema documents; every
request the schema allows accepted and every one it refuses refused (the schema and the validation
agree; the operations in POSITIVE_EXEMPT excepted from that one check); ``Allow`` right on a 405. Bounded: a few examples per operation, dispatcher off (queued runs
never execute), the never-ending SSE streams left out."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the `test` extra")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis.errors import Unsatisfiable  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import CHECKS as REGISTRY  # noqa: E402
from schemathesis.specs.openapi import checks as _openapi_checks  # noqa: E402, F401 (registers them)

from server.settings import Settings  # noqa: E402
from tests.support.server import Live, ThreadServer, free_port  # noqa: E402

pytestmark = pytest.mark.timeout(900)

EXAMPLES = 25  # per operation and per mode (valid and invalid inputs): ≈ 2-3 minutes here
CHECKS = REGISTRY.get_all()  # all of them (issue 35): not only 0 × 5xx and the response shapes
# Left over from issue 35, named so that nothing else slips by: operations where a schema-valid body
# can still be refused (422), so positive_data_acceptance alone is not asked of them (every other
# check is). (Body integers bounded at int64 / 2**62 were three more: schemathesis drew the bound as
# a double and sent one past it; bodies now keep I-JSON's exact range, server.models.JSON_INT_MAX.)
# A sweep grid's keys and values are checked against the config (a field path, a value of its type),
# which no JSON schema of a free-form grid can say.
POSITIVE_EXEMPT = {
    "POST /api/sweeps": "grid keys and values are config paths and values of their type",
    # a RunConfig's rules across fields (issue 36 moved every start-time check into the one
    # validation): env.image_size divisible by 2**len(perception.channels), m <= n, a latent
    # variant's simulator budget, eval ranges apart from training — no JSON schema can say these
    "POST /api/runs": "a config's cross-field rules (model validators)",
    "POST /api/estimate": "a config's cross-field rules (model validators)",
    # ids the schema describes (digits, from 1) name runs whose state decides: succeeded, one a seed,
    # the same seeds on both sides — the seed run here is queued, so an existing id is a 422 naming it
    "GET /api/compare/claim": "the runs' state and seeds, not their ids' form",
}


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("fuzz")
    settings = Settings(database_url=f"sqlite:///{tmp / 'experiments.db'}", artifacts_dir=tmp / "artifacts",
                        port=free_port(), viewer=False, dispatcher=False, web_dist=tmp / "no-web",
                        max_body_bytes=1 << 28)  # fmt: skip
    # (a body over the cap is a 413, which schemathesis does not count as refusing invalid data;
    # the cap has its own tests: a body schemathesis draws past the default 1 MiB reaches validation)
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
    assert set(POSITIVE_EXEMPT) <= {op.label for op in ops}, "an exemption names no operation"
    for op, mode in [(op, mode) for op in ops for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)]:
        checks = [
            c
            for c in CHECKS
            if not (op.label in POSITIVE_EXEMPT and c.__name__ == "positive_data_acceptance")
        ]

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
                  derandomize=True, database=None)  # fmt: skip
        def fuzz(case: Any) -> None:
            case.call_and_validate(checks=checks, timeout=30)  # noqa: B023 (called in this iteration)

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

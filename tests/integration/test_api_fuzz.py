"""Property-based fuzz of the REST API from its own OpenAPI schema (schemathesis) against a real
server over HTTP: no 5xx, and every answer (status, content type, headers, body) is the one the
schema describes, errors included. Valid and invalid inputs are generated; the examples are
bounded and derandomised so the test is repeatable and its time bounded."""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import positive_data_acceptance

from api.process import ServerProcess

KEY = "fuzz-key"
EXAMPLES = 30
"""Examples per operation and generation mode [-]."""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = tmp_path_factory.mktemp("fuzz") / "data"
    # Dispatch off: accepted campaigns are stored, not simulated (the fuzz tests the API).
    env = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_DISPATCH": "false",
           "FLEETSAFE_API_KEYS": KEY, "FLEETSAFE_MAX_RUNS": "1000",
           "FLEETSAFE_LOG_LEVEL": "WARNING"}  # fmt: skip
    with ServerProcess(data, env=env) as s:
        spec = {"name": "seed", "scenario": "motorway-hazards", "penetration_rates": [0.0],
                "mu": [0.8], "variants": ["off"], "seeds": 1, "duration_s": 61.0}  # fmt: skip
        r = httpx.post(f"{s.url}/campaigns", json=spec, headers={"Authorization": f"Bearer {KEY}"})
        assert r.status_code == 202
        yield s


@pytest.fixture(scope="module")
def api_schema(server):
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    schema.config.update(base_url=server.url)
    return schema


def fuzz_operation(operation, mode: GenerationMode) -> None:
    """EXAMPLES generated requests of one operation, every response checked."""

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
        phases=[Phase.explicit, Phase.generate, Phase.shrink],
    )
    def check(case) -> None:
        # A schema-valid campaign may still be refused with 422 for its grid or for a duration
        # inside the scenario's warm-up (rules across fields), so acceptance of every
        # valid-looking body is not required; every other check of schemathesis applies.
        case.call_and_validate(
            headers={"Authorization": f"Bearer {KEY}"},
            excluded_checks=[positive_data_acceptance],
            timeout=30,
        )

    check()


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
                         ids=["valid", "invalid"])  # fmt: skip
def test_the_api_answers_as_its_schema_says(api_schema, mode):
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) >= 11
    failures, fuzzed = [], 0
    for op in operations:
        try:
            fuzz_operation(op, mode)
            fuzzed += 1
        except Unsatisfiable:  # no parameter or body to make invalid (GET /health, ...)
            assert mode is GenerationMode.NEGATIVE, op.label
        except Exception as exc:  # collect all, report together
            failures.append(f"{op.label}: {exc}")
    assert not failures, "\n\n".join(failures)
    assert fuzzed >= (len(operations) if mode is GenerationMode.POSITIVE else 7)


def test_the_schema_describes_problem_answers(server):
    doc = httpx.get(f"{server.url}/openapi.json").json()
    post = doc["paths"]["/campaigns"]["post"]["responses"]
    assert set(post) >= {"202", "401", "403", "413", "422"}
    assert list(post["422"]["content"]) == ["application/problem+json"]
    assert "Location" in post["202"]["headers"]
    scenario = doc["components"]["schemas"]["CampaignCreate"]["properties"]["scenario"]
    assert "motorway-hazards" in scenario["enum"]  # only built-in scenarios, never a path

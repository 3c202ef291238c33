"""Property-based API testing with schemathesis over the server's own OpenAPI schema: for
generated requests to every operation (token revocation last, with tokens made for it), no
5xx, and documented responses match the schema."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import response_schema_conformance

from .served import serve_for_tests

ADMIN = "fuzz-admin-token-0123456789abcdef"


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    yield from serve_for_tests(tmp_path_factory.mktemp("fuzz"), ADMIN)


def fuzz(operation: Any, checks: list[Any], token: str = ADMIN) -> None:
    """Run generated cases of one operation against the server."""

    @given(case=operation.as_strategy())
    @settings(max_examples=15, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    def check(case: schemathesis.Case) -> None:
        response = case.call(headers={"Authorization": f"Bearer {token}"}, timeout=20)
        case.validate_response(response, checks=checks)

    check()


def test_no_server_errors_and_schema_conformance(fuzz_server):
    base, _, _ = fuzz_server
    schema = schemathesis.openapi.from_url(f"{base}/openapi.json")
    tried = []
    revocation = None
    for result in schema.get_all_operations():
        operation = result.ok()
        if operation.method.upper() == "DELETE" and "/tokens/" in operation.path:
            revocation = operation  # last: it may revoke the token it runs with
            continue
        # GET /health answers 503 on purpose when the twin is not ready (e.g. after a fuzzed
        # e-stop): a readiness probe's signal, not a server error
        checks = [response_schema_conformance] if operation.path.endswith("/health") else \
            [not_a_server_error, response_schema_conformance]
        fuzz(operation, checks)
        tried.append(f"{operation.method.upper()} {operation.path}")
    assert revocation is not None
    with httpx.Client(base_url=f"{base}/api/v1",
                      headers={"Authorization": f"Bearer {ADMIN}"}) as admin:
        made = [admin.post("/tokens", json={"name": f"fuzz-{i}", "role": "admin"}).json()
                for i in range(30)]  # ids the fuzzer's small numbers find
    fuzz(revocation, [not_a_server_error, response_schema_conformance], made[-1]["token"])
    tried.append(f"{revocation.method.upper()} {revocation.path}")
    assert len(tried) >= 21  # every REST operation, token revocation included

"""Schemathesis against the live server's OpenAPI spec: no input makes a server error.

Each operation's cases (valid and invalid, from the spec) are drawn by Hypothesis and sent over
real HTTP with a valid key; a 5xx, an undocumented status, accepted invalid data, or a JSON body
that contradicts the spec fails the test.
"""

from __future__ import annotations

import pytest
import schemathesis
from api_warehouse import LiveServer, build_warehouse
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

from api.keys import KeyStore
from api.main import create_app
from api.settings import ApiSettings
from openego_assets.licenses import LICENSES


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("api_fuzz")
    build_warehouse(data_dir)
    key = KeyStore.for_data_dir(data_dir).create("fuzz", ["hocap", "egodex", "hoi4d"], LICENSES)[0]
    with LiveServer(create_app(ApiSettings(data_dir=data_dir))) as srv:
        yield srv, key


def _operations(url: str):
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    ops = [r.ok() for r in schema.get_all_operations()]
    assert {op.path for op in ops} >= {"/healthz", "/v1/sources", "/v1/clips", "/v1/clips/{clip_id}/joints"}
    return ops


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_no_server_errors_and_spec_conformance(live, mode):
    srv, key = live
    checks = [not_a_server_error, status_code_conformance]
    if mode is GenerationMode.POSITIVE:
        checks.append(response_schema_conformance)
    else:
        checks.append(negative_data_rejection)
    for op in _operations(srv.url):

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def run(case):
            # JSON answers are the ones the spec describes in full; Arrow/Parquet are bytes.
            response = case.call(base_url=srv.url, headers={"X-API-Key": key, "Accept": "application/json"})
            if case.query and case.query.get("format") in ("arrow", "parquet"):
                case.validate_response(response, checks=[not_a_server_error, status_code_conformance])
            else:
                case.validate_response(response, checks=checks)

        try:
            run()
        except Unsatisfiable:
            # No parameter to make invalid (e.g. /healthz); the endpoints with inputs must not be.
            assert mode is GenerationMode.NEGATIVE and op.path in ("/healthz", "/v1/sources"), op.path

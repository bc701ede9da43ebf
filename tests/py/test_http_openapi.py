"""proto/openapi.json is true to the server: the same routes both ways, the same token rules, schemas
that are valid JSON Schema, references that resolve. (Responses are checked against it as they
arrive in test_http_api.py.)"""
import json
import os
import subprocess

import jsonschema

import slfm_http_support as hs

SPEC = hs.SPEC


def server_routes():
    out = subprocess.run([os.environ["SLFM_BIN"], "serve-mock", "--routes"], capture_output=True, text=True,
                         check=True).stdout
    routes = {}
    for line in out.splitlines():
        method, path, *flags = line.split()
        routes[(method, path)] = set(flags)
    return routes


def spec_routes():
    return {(m.upper(), p): op for p, item in SPEC["paths"].items() for m, op in item.items()}


def test_every_route_is_in_the_spec_and_back():
    served, documented = set(server_routes()), set(spec_routes())
    assert served - documented == set(), "served but not documented"
    assert documented - served == set(), "documented but not served"


def test_token_rules_agree():
    routes = server_routes()
    for key, op in spec_routes().items():
        flags = routes[key]
        security = op.get("security", SPEC["security"])
        needs = security == [{"bearerAuth": []}]
        assert needs == ("action" in flags), key
        assert (security == []) == ("public" in flags), key
        if "action" in flags:
            assert "401" in op["responses"] and "403" in op["responses"], key


def test_schemas_are_valid_and_refs_resolve():
    assert SPEC["openapi"].startswith("3.1")
    for name, schema in SPEC["components"]["schemas"].items():
        jsonschema.Draft202012Validator.check_schema(schema)
    resolver = jsonschema.RefResolver.from_schema(SPEC)

    def walk(node):
        if isinstance(node, dict):
            if "$ref" in node:
                resolver.resolve(node["$ref"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(SPEC)
    ids = [op["operationId"] for op in spec_routes().values()]
    assert len(ids) == len(set(ids))


def test_error_schema_rejects_what_it_should():
    ok = {"error": {"code": "not_found", "message": "no route"}}
    assert hs.schema_errors({"$ref": "#/components/schemas/Error"}, ok) == []
    for bad in ({"error": {"code": "NotFound", "message": "x"}}, {"error": {"message": "x"}}, {"code": "x"},
                {"error": {"code": "x", "message": "y", "extra": 1}}):
        assert hs.schema_errors({"$ref": "#/components/schemas/Error"}, bad), bad


def test_spec_is_the_embedded_copy(tmp_path):
    s = hs.start_mock(tmp_path)
    try:
        assert json.loads(s.get("/api/v1/openapi.json").body) == SPEC
    finally:
        s.stop()

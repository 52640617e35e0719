"""A small fuzz over the OpenAPI schema: every route, on both simulated rigs, with hostile
path/query/body values; the answer is never a 5xx, and a 4xx always says what is wrong."""

from __future__ import annotations

import itertools

import pytest

from tests.server.rig_double import auth

HOSTILE = ["", "x", "-1", "0", "1e308", "-1e308", "nan", "inf", "1" * 400, "P9", "null"]
BODIES = [
    None,
    {},
    [],
    "text",
    123,
    {"unknown": 1},
    {"run_ids": [1e308, -5]},
    {"points": [{"x_mm": None}]},
    {"waypoints": [[1, 2, 3]] * 3},
    {"pressures_kpa": [[1]]},
    {"segments": "all"},
    {"kind": {"nested": True}},
]


def _routes(spec):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield path, method, op


def _fill(path, value):
    out = path
    while "{" in out:
        start, end = out.index("{"), out.index("}")
        out = out[:start] + value + out[end + 1 :]
    return out


@pytest.fixture(scope="module")
def spec_client(tmp_path_factory):
    from fastapi.testclient import TestClient

    from server.app import create_app
    from tests.server.rig_double import make_settings

    s = make_settings(tmp_path_factory.mktemp("fuzz"))
    with TestClient(create_app(s, frontend_dir=None)) as c:
        lease = {r: c.post(f"/api/leases/{r}", headers=auth()).json()["lease_id"]
                 for r in ("magnetic", "soft")}  # fmt: skip
        yield c, c.get("/openapi.json").json(), lease


def test_no_input_makes_a_5xx(spec_client):
    c, spec, lease = spec_client
    checked = 0
    for path, method, op in _routes(spec):
        if path in ("/api/estop", "/api/estop/reset"):
            continue  # latching e-stop would only make every other route answer 409
        rig = "magnetic" if "/magnetic" in path else "soft"
        headers = auth(lease=lease[rig])
        params = [p["name"] for p in op.get("parameters", []) if p["in"] == "query"]
        for value, body in itertools.product(HOSTILE[:6] if "{" in path else [""], BODIES):
            url = _fill(path, value) if "{" in path else path
            query = {name: v for name, v in zip(params, itertools.cycle(HOSTILE), strict=False)}
            kw = {"headers": headers, "params": query}
            if method in ("post", "put") and body is not None:
                kw["json"] = body
            r = c.request(method.upper(), url, **kw)
            checked += 1
            assert r.status_code < 500, (method, url, query, body, r.status_code, r.text)
            if r.status_code >= 400:
                detail = r.json().get("detail")
                assert detail, (method, url, r.text)
    assert checked > 500

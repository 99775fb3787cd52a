"""Property test: malformed and extreme bodies never make /walks, /jobs or /footsteps answer 5xx."""

from __future__ import annotations


import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.main import create_app
from app.settings import Settings

API = "/api/v1"

numbers = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.floats(min_value=-1.0, max_value=1.0),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([0, 1, -1, 0.0, 1e-300, 1e300, -1e300, 0.005, 0.2, 0.8, 1.6, 200, 201, 10**6]),
)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    numbers,
    st.text(max_size=20),
    st.sampled_from(["talos", "hrp4c", "cart_table", "left", "right", "../x", "/etc/passwd"]),
)
json_values = st.recursive(
    scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=12), kids, max_size=4)),
    max_leaves=12,
)


def footstep():
    return st.fixed_dictionaries(
        {
            "side": st.one_of(st.sampled_from(["left", "right"]), scalars),
            "x": st.one_of(numbers, scalars),
            "y": st.one_of(numbers, scalars),
        },
        optional={"yaw": st.one_of(numbers, scalars), "extra": scalars},
    )


bodies = st.one_of(
    json_values,
    st.fixed_dictionaries(
        {},
        optional={
            "robot": scalars,
            "engine": st.one_of(scalars, st.sampled_from(["cart_table", "offline", "online1"])),
            "walk": st.one_of(
                json_values,
                st.fixed_dictionaries(
                    {"steps": st.one_of(st.integers(-5, 400), scalars)},
                    optional={k: st.one_of(numbers, scalars) for k in ("stride", "width", "turn", "lateral")},
                ),
            ),
            "footsteps": st.one_of(json_values, st.lists(footstep(), max_size=8)),
            "timing": st.one_of(
                json_values,
                st.dictionaries(
                    st.sampled_from(
                        ["single_support", "double_support", "initial_double_support", "final_double_support", "x"]
                    ),
                    numbers,
                    max_size=4,
                ),
            ),
            "sampling_period": st.one_of(numbers, scalars),
            "options": st.one_of(
                json_values,
                st.dictionaries(
                    st.sampled_from(["qe", "r", "preview_horizon", "basis_size", "eps", "zz"]),
                    st.one_of(numbers, scalars, st.lists(numbers, max_size=3)),
                    max_size=3,
                ),
            ),
            "include": st.one_of(
                json_values, st.fixed_dictionaries({}, optional={"joints": scalars, "multibody": scalars})
            ),
        },
    ),
)


@pytest.fixture(scope="module")
def client():
    # small limits: valid bodies stay cheap to compute (the limits themselves are tested in test_api.py);
    # a random job body may name a robot without a model (hrp4c on a fresh machine): its first-use
    # identification would take minutes, so it fails at once here (identification is tested in
    # test_api_identify.py)
    import engine.identification.run as run
    from engine.errors import ModelError

    def no_identification(*args, **kwargs):
        raise ModelError("identification is not run by the property tests")

    s = Settings(pool="thread", workers=2, max_steps=12, max_samples=5000, queue_bound=1000)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run, "identify", no_identification)
        with TestClient(create_app(s), raise_server_exceptions=False) as c:
            yield c


def _check(r):
    assert r.status_code < 500, (r.status_code, r.text[:500])
    if r.status_code == 422:
        detail = r.json()["detail"]
        assert isinstance(detail, list) and all("loc" in d and d["msg"] for d in detail)


@pytest.mark.slow
@settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(body=bodies, path=st.sampled_from(["/walks", "/jobs", "/footsteps"]))
def test_no_5xx(client, body, path):
    r = client.post(API + path, json=body)
    _check(r)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(
    raw=st.one_of(
        st.binary(max_size=200),
        st.text(max_size=200).map(str.encode),
        st.sampled_from(
            [
                b"NaN",
                b'{"walk": {"steps": Infinity}}',
                b'{"walk": {"steps": 1e999}}',
                b"[" * 5000,
                b'{"walk": {"steps": 2, "stride": -Infinity}}',
            ]
        ),
    )
)
def test_no_5xx_raw(client, raw):
    r = client.post(API + "/walks", content=raw, headers={"content-type": "application/json"})
    assert r.status_code < 500, (r.status_code, r.text[:500])

"""The OpenAPI document is the contract: schemathesis drives the app from it and checks every answer against it.

Bounded: MAX_EXAMPLES generated cases per operation in the fuzzing phase, besides the coverage
phase's boundary cases (a few hundred in all; QUADGAIT_CONTRACT_EXAMPLES asks for more, by hand).
Valid and invalid requests are both generated. Checks: no 5xx (not_a_server_error), every status
declared for its route (status_code_conformance), every body valid against its declared schema
(response_schema_conformance), the declared content type (content_type_conformance), and every
request the document calls invalid refused with a 4xx (negative_data_rejection: the schema says
what the app really accepts). The admin token is sent, so the identification and promotion routes
run past their 401: identification itself is stubbed (a random body must not start a real one;
test_api_identify.py tests it), as is the MuJoCo walk of include.simulation (seconds per case;
test_simulation.py tests it), and so is a batch job's run (test_api_batches.py runs real ones). The service's limits are small so that valid walks stay cheap.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

from app.main import create_app  # noqa: E402
from app.settings import Settings  # noqa: E402

pytestmark = pytest.mark.slow  # schemathesis over every route

MAX_EXAMPLES = int(os.environ.get("QUADGAIT_CONTRACT_EXAMPLES", 15))  # more for a deeper run by hand
TOKEN = "contract-token"
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    response_schema_conformance,
    content_type_conformance,
    negative_data_rejection,
]


FOLDER = Path(tempfile.mkdtemp(prefix="quadgait-contract-"))
SETTINGS = Settings(
    pool="thread",
    workers=2,
    max_steps=6,
    max_samples=2000,
    queue_bound=1000,
    admin_token=TOKEN,
    model_dir=FOLDER / "models",
    state_dir=FOLDER / "state",
)
APP = create_app(SETTINGS)
# the document the app serves (app.openapi() is what /openapi.json answers); the app's lifespan
# starts with the first case, inside the stubs below
schema = schemathesis.openapi.from_dict(APP.openapi())
schema.app = APP
# valid bodies (the 200s and the engine's refusals) and invalid ones (the 4xx bodies)
schema.config.generation.update(modes=[schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE])


@pytest.fixture(scope="module", autouse=True)
def _stubs():
    import engine.identification.run as run
    import engine.simulation.pipeline as sim
    from engine.errors import ParameterError

    def no_identification(*args, **kwargs):
        raise ParameterError("identification is not run by the contract test", field="robot")

    def no_simulation(pattern, robot, *args, **kwargs):
        return pattern

    def no_batch(
        *args, **kwargs
    ):  # a random valid body may ask for 100,000 walks; tests/test_api_batches.py runs real ones
        return ("error", ParameterError("batches are not run by the contract test", field="generate"))

    import app.batches

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(app.batches, "run_batch_job", no_batch)
        mp.setattr(run, "identify", no_identification)
        mp.setattr(sim, "add_simulation", no_simulation)
        yield
        from schemathesis.python.asgi import shutdown_lifespans

        shutdown_lifespans()  # the app's lifespan (its pool) ends with the module, not at exit
    shutil.rmtree(FOLDER, ignore_errors=True)


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_the_app_answers_as_its_openapi_document_says(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"}, checks=CHECKS)


def test_the_document_declares_the_bodies():
    """What the contract run relies on, stated: the 200 bodies by their models, the errors, oneOf, XML."""
    doc = APP.openapi()
    paths = doc["paths"]

    def ref(path, method, status, media="application/json"):
        return paths[f"/api/v1{path}"][method]["responses"][str(status)]["content"][media]["schema"]

    assert ref("/walks", "post", 200) == {"$ref": "#/components/schemas/PatternOut"}
    assert ref("/footsteps", "post", 200) == {"$ref": "#/components/schemas/PlanOut"}
    assert ref("/jobs/{job_id}/result", "get", 200) == {"$ref": "#/components/schemas/JobResult"}
    assert [r["$ref"].rsplit("/", 1)[1] for r in doc["components"]["schemas"]["JobResult"]["oneOf"]] == [
        "PatternOut",
        "FitReport",
        "BatchSummaryOut",
    ]
    assert ref("/robots/{name}/urdf", "get", 200, "application/xml") == {"type": "string"}
    assert set(paths["/api/v1/walks"]["post"]["responses"]) >= {"200", "400", "404", "409", "413", "422", "503"}
    assert set(paths["/api/v1/jobs"]["post"]["responses"]) >= {
        "200",
        "202",
        "401",
        "403",
        "404",
        "409",
        "413",
        "422",
        "503",
    }
    assert set(paths["/api/v1/jobs/{job_id}/result"]["get"]["responses"]) >= {"200", "404", "409", "410"}
    assert ref("/walks", "post", 422)["$ref"].endswith("/InvalidBody") and ref("/walks", "post", 404)["$ref"].endswith(
        "/ErrorBody"
    )
    schemas = doc["components"]["schemas"]
    array_of = {"type": "array", "items": {"$ref": "#/components/schemas/RobotListed"}}
    assert {k: v for k, v in ref("/robots", "get", 200).items() if k != "title"} == array_of
    assert ref("/robots/{name}", "get", 200) == {"$ref": "#/components/schemas/RobotOut"}
    assert ref("/engines", "get", 200)["items"] == {"$ref": "#/components/schemas/EngineInfo"}
    assert ref("/viewer", "get", 200) == {"$ref": "#/components/schemas/ViewerStatus"}
    assert ref("/viewer/show", "post", 200) == {"$ref": "#/components/schemas/ViewerShown"}
    assert ref("/robots/{name}/meshes/{path}", "get", 200, "application/octet-stream")["format"] == "binary"
    assert schemas["RobotOut"]["properties"]["quadratic_model"] == {"$ref": "#/components/schemas/QuadraticModelStatus"}
    # every answer of every route is declared with a body schema (200s and errors alike)
    for path, ops in paths.items():
        for method, op in ops.items():
            for status, answer in op["responses"].items():
                assert answer.get("content") and all(m.get("schema") for m in answer["content"].values()), (
                    method,
                    path,
                    status,
                )
    walk = schemas["WalkRequest"]
    assert walk["oneOf"] == [{"required": ["footsteps"]}, {"required": ["walk"]}]
    assert doc["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    # POST /jobs takes the token but needs it only for identification jobs: no token is an alternative
    assert paths["/api/v1/jobs"]["post"]["security"] == [{"HTTPBearer": []}, {}]
    assert paths["/api/v1/models/{robot}/promote"]["post"]["security"] == [{"HTTPBearer": []}]

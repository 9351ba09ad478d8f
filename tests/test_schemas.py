"""nerflocbench.schemas: the data_specs JSON Schemas checked with jsonschema, one-line errors
with jsonschema's error path."""

import re
import json

import jsonschema
import pytest

from nerflocbench.data_specs import spec_path
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.schemas import first_problem, load_json_schema, validate_against_schema

SCHEMAS = ["predictions.schema.json", "metrics.schema.json", "nerfstudio_objects.schema.json"]

def _box():
    return {"corners": [[0.1, 0.2, 1.0] for _ in range(8)], "category": "cup", "score": 0.5}


def _doc(views=3):
    return {"views": [{"shard": f"c{i}", "view": i, "boxes": [_box()]} for i in range(views)]}


@pytest.mark.parametrize("name", SCHEMAS)
def test_every_schema_is_a_valid_draft_2020_12_schema(name):
    schema = json.loads(spec_path(name).read_text())
    assert load_json_schema(name) == schema
    cls = jsonschema.validators.validator_for(schema)
    assert cls is jsonschema.Draft202012Validator
    cls.check_schema(schema)


def _set(path, value):
    def fn(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return fn


def _del(path):
    def fn(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return fn


B1 = ["views", 1, "boxes", 0]
LABEL = r"views\[1\] \(shard 'c1', view 1\)"


@pytest.mark.parametrize("mutate, expected", [
    (_del(["views"]), r"^missing key 'views'$"),
    (_set(["views"], {}), r"^views: expected array, got object$"),
    (_del(["views", 1, "shard"]), r"^views\[1\]: missing key 'shard'$"),
    (_del(B1 + ["score"]), rf"^{LABEL}\.boxes\[0\]: missing key 'score'$"),
    (_set(B1 + ["corners"], [[0, 0, 1]] * 7), rf"^{LABEL}\.boxes\[0\]\.corners: expected 8 items, got 7$"),
    (_set(B1 + ["corners"], [[0, 0]] * 8), r"\.corners\[0\]: expected 3 items, got 2$"),
    (_set(B1 + ["corners"], [[0, 0, "a"]] * 8), r"\.corners\[0\]\[2\]: expected number, got string$"),
    (_set(B1 + ["corners"], [[0, 0, True]] * 8), r"\.corners\[0\]\[2\]: expected number, got boolean$"),
    (_set(B1 + ["corners"], [[0, 0, float("nan")]] * 8), r"\.corners\[0\]\[2\]: non-finite number nan$"),
    (_set(B1 + ["corners"], [[0, 0, 10 ** 400]] * 8), r"\.corners\[0\]\[2\]: integer out of range \(401 digits\)$"),
    (_set(B1 + ["score"], float("inf")), r"\.boxes\[0\]\.score: non-finite number inf$"),
    (_set(B1 + ["score"], True), r"\.score: expected number, got boolean$"),
    (_set(B1 + ["category"], "cup\x00"), r"\.category: string holds a non-printable character"),
    (_set(B1 + ["category"], 6), r"\.category: expected string, got integer$"),
    (_set(["views", 1, "view"], "1"), r"^views\[1\] \(shard 'c1', view '1'\)\.view: expected integer, got string$"),
    (_set(["views", 1, "view"], 1.0), r"\.view: expected integer, got number$"),
    (_set(["views", 1, "view"], -1), r"\.view: -1 is below the minimum 0$"),
])
def test_predictions_problems_are_one_line_with_the_path(mutate, expected):
    doc = _doc()
    mutate(doc)
    problem = first_problem(doc, "predictions.schema.json")
    assert problem is not None and "\n" not in problem
    assert re.search(expected, problem), problem
    with pytest.raises(NerfLocBenchError) as info:
        validate_against_schema(doc, "predictions.schema.json", "p.json")
    assert str(info.value) == f"p.json: {problem}"


def test_conforming_documents_pass_and_the_fast_path_agrees():
    doc = _doc(50)
    assert first_problem(doc, "predictions.schema.json") is None
    validate_against_schema(doc, "predictions.schema.json", "p.json")    # no error
    # the fast numeric-array path and jsonschema's own items agree on what is a problem
    doc["views"][7]["boxes"][0]["corners"][5][1] = "x"
    assert first_problem(doc, "predictions.schema.json").endswith(
        ".boxes[0].corners[5][1]: expected number, got string")


def test_the_first_problem_in_document_order_is_reported():
    doc = _doc(5)
    doc["views"][3]["boxes"][0]["score"] = "high"
    doc["views"][1]["boxes"][0]["score"] = "low"
    assert first_problem(doc, "predictions.schema.json").startswith("views[1] ")


def test_objects_and_metrics_schemas():
    obj = {"id": 1, "category": "cup", "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
           "translation": [0, 0, 0], "scale": [1, 1, 1]}
    assert first_problem({"objects": [obj]}, "nerfstudio_objects.schema.json") is None
    bad = dict(obj, scale=[1, 0, 1])
    assert first_problem({"objects": [bad]}, "nerfstudio_objects.schema.json") == \
        "objects[0].scale[1]: 0 must be above 0"
    bad = dict(obj, id=True)
    assert first_problem({"objects": [bad]}, "nerfstudio_objects.schema.json") == \
        "objects[0].id: expected integer, got boolean"
    problem = first_problem({"format": "nerflocbench-metrics"}, "metrics.schema.json")
    assert problem.startswith("missing key ")


def test_a_schema_given_as_a_dict():
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object",
              "properties": {"n": {"type": ["integer", "null"], "maximum": 3}}}
    assert first_problem({"n": None}, schema) is None
    assert first_problem({"n": 4}, schema) == "n: 4 is above the maximum 3"
    assert first_problem({"n": float("nan")}, schema) == "n: non-finite number nan"

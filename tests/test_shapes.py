"""The API's models made from the twin's own declarations (server/shapes.py): each shape the
library and the API share is declared once, so the API's fields are the library's, with the
library's descriptions and defaults, and a value's JSON is its model's dump."""

from __future__ import annotations

import dataclasses

import numpy as np

from server import models
from twin.arm.ik import IKSolution, ik_closed_form
from twin.arm.model import DHRow
from twin.cell import job


def fields(model) -> set[str]:
    return set(model.model_json_schema()["properties"])


def test_the_api_models_have_the_library_s_fields_and_descriptions():
    assert fields(models.IKSolutionModel) == set(IKSolution._fields)
    assert fields(models.DHRowModel) == set(DHRow._fields)
    assert fields(models.Job) == {f.name for f in dataclasses.fields(job.Job)}
    assert fields(models.JobPieceStatus) == {f.name for f in dataclasses.fields(job.JobPiece)}
    schema = models.DHRowModel.model_json_schema()["properties"]
    assert schema["theta_offset"]["description"] == "rad (theta = q + offset)"
    assert models.JobRequest.model_fields["at_end"].default == job.AT_END_DEFAULT


def test_a_library_value_validates_into_its_model(model):
    solution = ik_closed_form(model, (0.0, 0.9, 0.3), -np.pi / 2).solutions[0]
    shown = models.IKSolutionModel.model_validate(solution, from_attributes=True).model_dump()
    assert shown["joints"] == solution.joints.tolist() and shown["branch"] == solution.branch
    row = models.DHRowModel.model_validate(model.dh_table()[1], from_attributes=True)
    assert row.model_dump() == model.dh_table()[1]._asdict()

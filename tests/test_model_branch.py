"""The model on one branch of an axis tree: --branch takes its length and circumference."""

import json

import pytest

from airwayimg.errors import ParameterError
from airwayimg.model.generation import branch_geometry, geometry_dimensions

TREE_GEOMETRY = {
    "axis_length_um": 600.0, "mid_wall_circumference_um": 150.0, "main_branch_id": 1,
    "n_branches": 3,
    "tree": {"nodes": [], "edges": [], "branches": [
        {"branch_id": 0, "length_um": 150.0, "mid_wall_circumference_um": 170.0},
        {"branch_id": 1, "length_um": 280.0, "mid_wall_circumference_um": 168.0},
        {"branch_id": 2, "length_um": 170.0, "mid_wall_circumference_um": 120.0,
         "apical_circumference_um": 70.0, "basal_circumference_um": 170.0},
    ]},
}


def test_default_is_the_longest_branch():
    dims = geometry_dimensions(TREE_GEOMETRY)
    assert dims["length_um"] == 280.0 and dims["height_um"] == 168.0
    assert geometry_dimensions(TREE_GEOMETRY, branch_id=2)["height_um"] == 120.0


def test_one_tube_geometry_is_branch_zero():
    one = {"axis_length_um": 200.0, "mid_wall_circumference_um": 180.0}
    assert geometry_dimensions(one, branch_id=0) == geometry_dimensions(one)
    with pytest.raises(ParameterError, match="one tube"):
        geometry_dimensions(one, branch_id=1)


def test_unknown_branch():
    with pytest.raises(ParameterError, match="no branch 7.*0, 1, 2"):
        branch_geometry(TREE_GEOMETRY, 7)


def test_cli_model_branch(tmp_path, capsys):
    from airwayimg.cli import main

    g = tmp_path / "geometry.json"
    g.write_text(json.dumps(TREE_GEOMETRY))
    out = tmp_path / "m"
    assert main(["model", "--geometry", str(g), "--branch", "2", "--steps", "3", "--out",
                 str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["branch_id"] == 2
    assert summary["parameters"]["length_um"] == 170.0
    assert summary["parameters"]["height_um"] == 120.0
    assert main(["model", "--geometry", str(g), "--branch", "9", "--steps", "3", "--out",
                 str(tmp_path / "bad"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no branch 9" in err and "geometry.json" in err
    assert not (tmp_path / "bad").exists()

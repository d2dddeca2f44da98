"""The public names are importable where a user looks, and the README's Python example runs."""

import re
from pathlib import Path

import numpy as np
import pytest

import airwayimg
import airwayimg.reconstruct as reconstruct

README = Path(__file__).resolve().parents[1] / "README.md"


def test_top_level_api():
    from airwayimg import read_stack, reconstruct_stack, run_model, spindle_angles
    from airwayimg.io import read_stack as io_read_stack
    from airwayimg.model.run import run_model as model_run_model
    from airwayimg.reconstruct.pipeline import reconstruct_stack as pipeline_reconstruct
    from airwayimg.spindles.geometry import spindle_angles as geometry_spindle_angles

    assert read_stack is io_read_stack and run_model is model_run_model
    assert reconstruct_stack is pipeline_reconstruct
    assert spindle_angles is geometry_spindle_angles
    for name in airwayimg.__all__:
        assert getattr(airwayimg, name) is not None, name
        assert name in dir(airwayimg)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        airwayimg.nope  # noqa: B018


def test_stage_functions_from_reconstruct():
    from airwayimg.reconstruct import (
        classify_lumen,
        compute_axis,
        find_loops,
        reconstruct_slice,
        select_objects,
        smooth_mask,
        stick_filter,
        surface_from_masks,
        threshold_mask,
    )

    for fn in (classify_lumen, compute_axis, find_loops, reconstruct_slice, select_objects,
               smooth_mask, stick_filter, surface_from_masks, threshold_mask):
        assert callable(fn) and fn.__doc__
    for name in reconstruct.__all__:
        assert getattr(reconstruct, name) is not None, name


def test_reconstruction_fields_are_typed():
    import dataclasses
    import typing

    from airwayimg.reconstruct.pipeline import Reconstruction

    hints = typing.get_type_hints(Reconstruction)
    for f in dataclasses.fields(Reconstruction):
        assert f.name in hints and hints[f.name] is not typing.Any, f.name


def _readme_python():
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_python_example_runs(tmp_path, monkeypatch):
    from airwayimg.io import write_stack_tiff
    from airwayimg.synthetic import make_spindles, make_synthetic_stack

    s = make_synthetic_stack("straight", seed=4, shape=(14, 160, 160), lumen_radius_um=12.0,
                             wall_thickness_um=9.0)
    write_stack_tiff(tmp_path / "stack.tif", s.image, voxel_size_um=s.voxel_size_um)
    poles, _truth = make_spindles(s, n=6, seed=4)
    poles.to_csv(tmp_path / "spindles.csv", index=False)
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(_readme_python(), str(README), "exec"), scope)  # noqa: S102
    g = scope["rec"].geometry()
    assert g["lumen_radius_um"] == pytest.approx(s.lumen_radius_um, rel=0.1)
    angles = scope["angles"]
    assert len(angles) == 6 and angles["angle_to_axis_deg"].between(0, 90).all()
    assert np.isfinite(scope["model"].summary["final"]["L_over_H"])


ROOT = README.parent


def _source_files():
    for folder in ("airwayimg", "tests", "benchmarks"):
        yield from (ROOT / folder).rglob("*.py")
    yield README


def test_references_point_into_the_repository():
    """Code and docs point to docs/method.md, never to notes that are not in the repository,
    and every section they name exists there."""
    method = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")
    headings = {ln.lstrip("#").strip() for ln in method.splitlines() if ln.startswith("#")}
    outside = re.compile(r"DESIGN\.md|STYLE\.md|seed/\d")
    named = re.compile(r"docs/method\.md``?\)?,?\s*\(?\"([^\"]+)\"", re.S)
    for path in _source_files():
        if path.name == "test_public_api.py":
            continue
        text = path.read_text(encoding="utf-8")
        assert not outside.search(text), f"{path}: refers to a file outside the repository"
        for section in named.findall(text):
            section = " ".join(section.split())
            assert section in headings, f"{path}: docs/method.md has no section {section!r}"

"""Tests of airwayimg.report and ``airwayimg report`` on the bundled synthetic sample."""

from __future__ import annotations

import io
import json
import re
import shutil
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from airwayimg import report as rp
from airwayimg.cli import main
from airwayimg.errors import AirwayImgError, ParameterError
from airwayimg.model.figures import bin_fractions

SAMPLE = Path(__file__).resolve().parents[1] / "sample_synthetic"
MODEL_STEPS = 40


@pytest.fixture(scope="module")
def full_dir(tmp_path_factory):
    """process (+ mesh, QC) + angles + model outputs of the sample, built once."""
    d = tmp_path_factory.mktemp("report") / "proc"
    assert (
        main(
            [
                "process",
                str(SAMPLE / "stack.tif"),
                "--out",
                str(d),
                "--export",
                str(d / "mesh.vtu"),
                "--qc",
                str(d / "qc"),
                "--quiet",
            ]
        )
        == 0
    )
    assert main(["angles", str(d), str(SAMPLE / "spindles.csv"), "--quiet"]) == 0
    assert (
        main(
            [
                "model",
                "--geometry",
                str(d / "geometry.json"),
                "--steps",
                str(MODEL_STEPS),
                "--out",
                str(d / "model"),
                "--quiet",
            ]
        )
        == 0
    )
    return d


@pytest.fixture(scope="module")
def full_report(full_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("full_out") / "full.html"
    return rp.build_report(full_dir, output=out)


def _process_only(src: Path, dst: Path) -> Path:
    """A folder with only contours.csv, axis.csv and geometry.json (no mesh, QC, angles, model)."""
    dst.mkdir(parents=True)
    for name in ("contours.csv", "axis.csv"):
        shutil.copy(src / name, dst / name)
    g = json.loads((src / "geometry.json").read_text())
    g["outputs"] = {
        k: str(dst / Path(v).name)
        for k, v in g["outputs"].items()
        if k in ("contours", "axis", "geometry")
    }
    (dst / "geometry.json").write_text(json.dumps(g))
    return dst


def _pixel_var(path_or_bytes) -> float:
    src = io.BytesIO(path_or_bytes) if isinstance(path_or_bytes, bytes) else path_or_bytes
    img = np.asarray(mpimg.imread(src, format="png"), float)
    return float(img[..., :3].var())


def _files(d: Path) -> set:
    return {p.relative_to(d) for p in d.rglob("*")}


# ------------------------------------------------------------------------- full folder
def test_every_section_present_and_every_figure_produced(full_report):
    r = full_report
    assert r.present == list(rp.SECTION_IDS)
    assert r.absent == {}
    expected = {
        "qc_slice_013.png",
        "qc_slice_023.png",
        "qc_slice_034.png",
        "surfaces_3d.png",
        "surfaces_top.png",
        "axis.png",
        "profile.png",
        "angles.png",
        "model_timeseries.png",
        "model_tissue_final.png",
        "division_angles.png",
    }
    assert set(r.figure_paths) == expected
    fig_dir = r.html_path.with_name("full_figures")
    for name, p in r.figure_paths.items():
        assert p.parent == fig_dir and p.is_file()
        # not blank: a white or single-colour image has variance 0
        assert _pixel_var(p) > 2e-3, name


def test_html_self_contained_with_every_section(full_report):
    text = full_report.html_path.read_text(encoding="utf-8")
    for sid in rp.SECTION_IDS:
        assert f'<section id="{sid}">' in text
        assert f'href="#{sid}"' in text
    srcs = re.findall(r'src="([^"]*)"', text)
    assert len(srcs) == len(full_report.figure_paths)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    hrefs = re.findall(r'href="([^"]*)"', text)
    assert hrefs and all(h.startswith("#") for h in hrefs)
    assert "<script" not in text.lower()
    # the embedded images are the PNGs written beside the HTML
    for s in srcs:
        import base64

        data = base64.b64decode(s.split(",", 1)[1])
        assert data.startswith(b"\x89PNG") and _pixel_var(data) > 2e-3
    assert "absent:" not in text and "unavailable:" not in text


def test_numbers_match_the_files(full_dir, full_report):
    rep = full_report.report
    axis = pd.read_csv(full_dir / "axis.csv")
    prof = rep.section("profile").tables[0][1].set_index("quantity")
    assert prof.loc["lumen radius (um)", "median"] == pytest.approx(
        np.median(axis["lumen_radius_um"]), rel=1e-3
    )
    assert prof.loc["wall thickness (um)", "median"] == pytest.approx(
        np.median(axis["wall_thickness_um"]), rel=1e-3
    )
    assert prof.loc["lumen radius (um)", "n"] == len(axis)
    geo = json.loads((full_dir / "geometry.json").read_text())
    inp = rep.section("input").tables[0][1].set_index("quantity")["value"]
    assert inp["voxel size dz, dy, dx (um)"] == "2.0, 0.8, 0.8"
    assert inp["stack shape z, y, x (voxels)"] == ", ".join(map(str, geo["stack_shape"]))
    assert inp["airwayimg version of the process run"] == geo["version"]
    # the sample is a banana of lumen radius 16 um, wall 12 um (truth.json)
    assert 14.0 < np.median(axis["lumen_radius_um"]) < 18.0
    # angle table = the summary the angles command wrote
    summ = json.loads((full_dir / "angles_summary.json").read_text())
    tab = rep.section("angles").tables[0][1].set_index("angle")
    for name, e in summ["angles"].items():
        assert tab.loc[name, "p-value"] == pytest.approx(e["p_value"], rel=1e-3)
        assert tab.loc[name, "n"] == e["n"] == 40
    # model numbers = summary.json; division table counts = divisions.csv rows
    ms = json.loads((full_dir / "model" / "summary.json").read_text())
    mt = rep.section("model").tables[0][1].set_index("quantity")["value"]
    assert mt["divisions"] == ms["n_divisions"]
    assert mt["L/H ratio final / initial"] == pytest.approx(ms["L_over_H_ratio"], rel=1e-3)
    dtab = next(t for title, t in rep.section("model").tables if title.startswith("Division"))
    dtab = dtab.set_index("sample")
    n_div = len(pd.read_csv(full_dir / "model" / "divisions.csv"))
    assert dtab.loc["model: division to axis", "n"] == n_div
    assert dtab.loc["measured: in-plane angle", "n"] == 40
    # the minimal width recomputed from every apical loop is the process run's (one lumen here)
    ax = rep.section("axis").tables[0][1].set_index("quantity")["value"]
    assert ax["minimal width, recomputed from all apical loops (um)"] == pytest.approx(
        geo["minimal_width_um"], rel=1e-3
    )


def test_cli_default_output(full_dir, capsys):
    assert main(["report", str(full_dir), "--no-3d"]) == 0
    out = capsys.readouterr().out
    html = full_dir / "report.html"
    assert html.is_file() and str(html) in out
    assert (full_dir / "report_figures" / "axis.png").is_file()
    assert not (full_dir / "report_figures" / "surfaces_3d.png").exists()
    assert "unavailable: 3-D rendering switched off" in html.read_text()
    assert "surfaces: unavailable" in out


# ------------------------------------------------------------------------- missing parts
def test_process_only_folder_reports_absent_parts(full_dir, tmp_path):
    d = _process_only(full_dir, tmp_path / "bare")
    res = rp.build_report(d)
    assert res.html_path == d / "report.html"
    assert set(res.absent) == {"stages", "surfaces", "angles", "model"}
    assert "--qc" in res.absent["stages"][0]
    assert "--export" in res.absent["surfaces"][0]
    assert res.absent["angles"] == [
        (f"absent: angles.csv (run `airwayimg angles {d} SPINDLES.csv` to add it)")
    ]
    assert "airwayimg model --geometry" in res.absent["model"][0]
    # tables still there; the 3-D view falls back to the contour polylines
    assert res.present == ["input", "stages", "surfaces", "axis", "profile"]
    assert set(res.figure_paths) == {
        "surfaces_3d.png",
        "surfaces_top.png",
        "axis.png",
        "profile.png",
    }
    for p in res.figure_paths.values():
        assert _pixel_var(p) > 2e-3
    text = res.html_path.read_text()
    for sid in rp.SECTION_IDS:
        assert f'<section id="{sid}">' in text
    assert "absent: angles.csv" in text and "<code>airwayimg angles" in text


def test_partial_model_folder(full_dir, tmp_path):
    """A hand-written timeseries.csv and divisions.csv (no summary, no tissue PNG)."""
    d = _process_only(full_dir, tmp_path / "m")
    shutil.copy(full_dir / "angles.csv", d / "angles.csv")
    (d / "model").mkdir()
    steps = np.arange(11)
    pd.DataFrame(
        {
            "step": steps,
            "L_um": 200 + steps,
            "H_um": 180.0 - steps,
            "L_over_H": (200 + steps) / (180.0 - steps),
            "n_cells": 360 + steps,
            "mean_q": 1.4,
            "fraction_elongated": np.linspace(0.2, 0.5, 11),
        }
    ).to_csv(d / "model" / "timeseries.csv", index=False)
    pd.DataFrame(
        {
            "step": [1, 2, 3, 4],
            "cell_id": [0, 1, 2, 3],
            "q": 1.6,
            "long_axis_deg": 0.0,
            "division_deg": [5.0, 15.0, 15.0, 85.0],
            "division_to_axis_deg": [5.0, 15.0, 15.0, 85.0],
            "elongated": True,
        }
    ).to_csv(d / "model" / "divisions.csv", index=False)
    rep = rp.collect_report(d, render_3d=False)
    m = rep.section("model")
    assert [f.name for f in m.figures] == ["model_timeseries.png", "division_angles.png"]
    assert any("tissue_final.png" in a for a in m.absent)
    assert any("summary.json" in a for a in m.absent)
    run = m.tables[0][1].set_index("quantity")["value"]
    assert run["steps"] == 10 and run["fraction elongated final"] == 0.5
    dt = next(t for title, t in m.tables if title.startswith("Division")).set_index("sample")
    row = dt.loc["model: division to axis"]
    assert (row["n"], row["mean_deg"], row["median_deg"]) == (4, 30.0, 15.0)
    assert (row["frac_0_30"], row["frac_30_60"], row["frac_60_90"]) == (0.75, 0.0, 0.25)
    for f in m.figures:
        assert _pixel_var(f.png) > 2e-3


def test_bin_fractions_and_figure():
    edges = rp.DIVISION_BINS_DEG
    fr = bin_fractions([5.0, 15.0, 15.0, 90.0], edges)
    assert fr.sum() == pytest.approx(1.0)
    assert fr[0] == 0.25 and fr[1] == 0.5 and fr[-1] == 0.25  # 90 falls in the last bin
    fig = rp.division_angles_figure({}, [])  # nothing to show still gives the null line
    assert len(fig.axes) == 1


def test_render_failure_is_reported_unavailable(full_dir, tmp_path, monkeypatch):
    d = _process_only(full_dir, tmp_path / "r")
    from airwayimg.report import render

    monkeypatch.setattr(render, "_RENDER_CHILD", "import sys; sys.exit('no OpenGL context here')")
    rep = rp.collect_report(d)
    s = rep.section("surfaces")
    assert s.figures == []
    assert any(
        a.startswith("unavailable: the pyvista rendering failed (no OpenGL context here")
        for a in s.absent
    )
    assert s.present  # the numbers table stays


# ------------------------------------------------------------------------- bad input
def test_non_process_folder_is_one_sentence_error(tmp_path, capsys):
    d = tmp_path / "notproc"
    d.mkdir()
    (d / "data.csv").write_text("a,b\n1,2\n")
    before = _files(d)
    assert main(["report", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no axis.csv" in err and str(d) in err
    assert _files(d) == before
    with pytest.raises(AirwayImgError, match="is not a folder"):
        rp.build_report(tmp_path / "missing")
    assert not (tmp_path / "missing").exists()


def test_malformed_geometry_and_bad_output(full_dir, tmp_path, capsys):
    d = _process_only(full_dir, tmp_path / "g")
    with pytest.raises(ParameterError, match=r"must end in \.html"):
        rp.build_report(d, output=tmp_path / "report.pdf")
    (d / "geometry.json").write_text("{not json")
    before = _files(d)
    assert main(["report", str(d), "--quiet"]) == 2
    assert "geometry.json" in capsys.readouterr().err
    assert _files(d) == before


def test_unreadable_optional_file_is_unavailable_not_error(full_dir, tmp_path):
    d = _process_only(full_dir, tmp_path / "u")
    (d / "angles.csv").write_text("spindle_id,x_um\n0,1\n")
    rep = rp.collect_report(d, render_3d=False)
    (msg,) = rep.section("angles").absent
    assert msg.startswith("unavailable: angles.csv lacks column(s) angle_to_axis_deg")

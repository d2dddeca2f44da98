"""``airwayimg batch`` on a real 2-worker Dask LocalCluster (processes, no dashboard).

Four small synthetic stacks (straight tubes at 10, 20, 60 and 70 deg, 16 x 128 x 128 at
4.5 x 1.2 x 1.2 um, each named ``stack.tif`` in its own folder) and one corrupt TIFF.  The
cluster is started once for the module and handed to :func:`run_batch`; one test goes
through ``main([...])``, which starts its own cluster.
"""

from __future__ import annotations

import io as _io
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

distributed = pytest.importorskip("distributed", reason="the batch runs on dask.distributed")

from airwayimg._dask import local_cluster  # noqa: E402
from airwayimg.batch import (  # noqa: E402
    BATCH_FILES,
    collect_stacks,
    group_tests,
    group_tests_frame,
    read_manifest,
    run_batch,
)
from airwayimg.cli import main  # noqa: E402
from airwayimg.errors import MissingDependencyError, ParameterError  # noqa: E402
from airwayimg.io import content_sha256, write_csv, write_stack_tiff  # noqa: E402
from airwayimg.process import process_stack  # noqa: E402
from airwayimg.reconstruct.pipeline import ReconstructionParams  # noqa: E402
from airwayimg.synthetic import make_spindles, make_synthetic_stack  # noqa: E402

SHAPE = (16, 128, 128)
VOXEL = (4.5, 1.2, 1.2)
ANGLES_DEG = (10.0, 20.0, 60.0, 70.0)


@pytest.fixture(scope="module")
def client():
    """A real LocalCluster: 2 worker processes, no dashboard (see ``local_cluster``)."""
    import os

    names = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
             "MALLOC_TRIM_THRESHOLD_", "PYTHONHASHSEED")
    env = {k: os.environ.get(k) for k in names}
    with local_cluster(2) as cluster, distributed.Client(cluster) as c:
        # the nannies' variables for their workers did not leak into this process
        assert {k: os.environ.get(k) for k in names} == env
        workers_env = c.run(lambda: {k: os.environ.get(k) for k in
                                     ("OMP_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")})
        assert len(workers_env) == 2
        for v in workers_env.values():  # one BLAS/OpenMP thread, no aggressive malloc trim
            assert v["OMP_NUM_THREADS"] == "1"
            assert v["MALLOC_TRIM_THRESHOLD_"] == env.get("MALLOC_TRIM_THRESHOLD_")
        yield c


def _write_study(root: Path) -> Path:
    """Four tubes (lung0..3, each stack.tif + spindles.csv), a corrupt TIFF, a manifest."""
    rows = []
    for i in range(4):
        d = root / f"lung{i}"
        d.mkdir(parents=True)
        s = make_synthetic_stack(
            "straight", shape=SHAPE, voxel_size_um=VOXEL, angle_deg=ANGLES_DEG[i], seed=i
        )
        write_stack_tiff(d / "stack.tif", s.image, voxel_size_um=VOXEL)
        poles, _ = make_spindles(s, n=12, seed=i)
        write_csv(poles, d / "spindles.csv")
        rows.append({"id": f"L{i}", "path": f"lung{i}/stack.tif",
                     "spindles": f"lung{i}/spindles.csv",
                     "genotype": "wt" if i < 2 else "ko", "litter": i // 2})
    (root / "bad").mkdir()
    (root / "bad" / "stack.tif").write_bytes(b"II*\x00 truncated, not an image")
    rows.append({"id": "bad", "path": "bad/stack.tif", "spindles": "", "genotype": "ko",
                 "litter": 9})
    pd.DataFrame(rows).to_csv(root / "manifest.csv", index=False)
    return root / "manifest.csv"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    return _write_study(root)


@pytest.fixture(scope="module")
def first_run(study, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    calls = []
    res = run_batch([study], out, group="genotype", client=client,
                    progress=lambda d, t, item: calls.append((d, t, item)))
    return out, res, calls


def _geometry(path: Path) -> dict:
    g = json.loads(path.read_text())
    g.pop("input")
    g.pop("outputs")
    g.pop("output_files", None)  # digests of files whose floats differ in the 12th digit
    return g


def _same(a, b) -> bool:
    """Equal JSON values; floats to 1e-10 relative: the surface areas differ in the 12th digit
    between two runs of 'process' itself (a multi-threaded reduction), batch or not."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=1e-10)
    return a == b


def test_batch_matches_sequential_process(study, first_run, tmp_path):
    out, res, _ = first_run
    root = study.parent
    for i in range(4):
        seq = tmp_path / f"seq{i}"
        process_stack(root / f"lung{i}" / "stack.tif", out_dir=seq)
        got = out / f"L{i}" / "process"
        assert sorted(p.name for p in got.iterdir()) == sorted(p.name for p in seq.iterdir())
        for name in ("contours.csv", "axis.csv"):
            assert (got / name).read_bytes() == (seq / name).read_bytes(), name
        record = json.loads((out / f"L{i}" / "batch_record.json").read_text())
        assert sorted(record["outputs"]) == sorted(  # all but the hidden result record
            [f"process/{p.name}" for p in got.iterdir() if not p.name.startswith(".")]
            + ["angles/angles.csv", "angles/angles_summary.json"])
        assert _same(_geometry(got / "geometry.json"), _geometry(seq / "geometry.json"))
        # the angles are those of 'airwayimg angles' on the sequential result
        assert main(["angles", str(seq), str(root / f"lung{i}" / "spindles.csv"),
                     "--quiet"]) == 0
        assert (out / f"L{i}" / "angles" / "angles.csv").read_bytes() == (
            seq / "angles.csv").read_bytes()


def test_batch_tables(first_run):
    out, res, calls = first_run
    assert [p.name for p in res.files.values()] == list(BATCH_FILES)
    assert all((out / n).is_file() for n in BATCH_FILES)
    summary = pd.read_csv(out / "batch_summary.csv")
    assert summary["id"].tolist() == ["L0", "L1", "L2", "L3"]
    assert summary["genotype"].tolist() == ["wt", "wt", "ko", "ko"]
    assert summary["litter"].tolist() == [0, 0, 1, 1]
    assert not summary["reused"].any()
    for _, row in summary.iterrows():
        g = json.loads((out / row["id"] / "process" / "geometry.json").read_text())
        assert row["axis_length_um"] == pytest.approx(g["axis_length_um"], rel=1e-9)
        assert row["lumen_radius_um"] == pytest.approx(g["lumen_radius_um"], rel=1e-9)
        a = pd.read_csv(out / row["id"] / "angles" / "angles.csv")
        assert row["n_spindles"] == len(a) == 12
        assert row["angle_to_axis_mean_deg"] == pytest.approx(a["angle_to_axis_deg"].mean())
        # the synthetic tube's lumen radius is 16 um
        assert row["lumen_radius_um"] == pytest.approx(16.0, rel=0.08)
    angles = pd.read_csv(out / "batch_angles.csv")
    assert len(angles) == 48
    assert angles.groupby("id").size().to_dict() == {"L0": 12, "L1": 12, "L2": 12, "L3": 12}
    # manifest columns carried; the spindle file's own 'genotype' column yields to the manifest's
    assert angles.groupby("id")["genotype"].first().tolist() == ["wt", "wt", "ko", "ko"]
    assert "spindles_genotype" in angles.columns
    # progress: one call per stack
    assert [c[0] for c in calls] == [1, 2, 3, 4, 5] and all(c[1] == 5 for c in calls)


def test_corrupt_stack_fails_alone(study, first_run):
    out, res, calls = first_run
    assert not res.ok and res.n_failed == 1 and res.n_done == 4
    failures = pd.read_csv(out / "batch_failures.csv")
    assert failures["id"].tolist() == ["bad"]
    assert failures["genotype"].tolist() == ["ko"]
    err = failures["error"].iloc[0]
    assert err.startswith(str(study.parent / "bad" / "stack.tif")) and "\n" not in err
    assert not (out / "bad" / "process").exists()
    assert any(item.startswith("bad: FAILED") for _, _, item in calls)
    run = json.loads((out / "batch_run.json").read_text())
    assert run["n_failed"] == 1 and run["n_done"] == 4


def test_group_tests_written(first_run):
    out, res, _ = first_run
    tests = json.loads((out / "batch_tests.json").read_text())
    assert tests["group_column"] == "genotype"
    assert tests["groups"] == {"ko": {"n_stacks": 2, "n_spindles": 24},
                               "wt": {"n_stacks": 2, "n_spindles": 24}}
    spindle = [t for t in tests["tests"] if t["unit"] == "spindle"]
    assert {t["angle"] for t in spindle} == {"angle_to_axis_deg", "in_plane_angle_deg",
                                             "tilt_deg"}
    assert all(t["n"] == [24, 24] for t in spindle)
    assert all(0 <= t["p_value"] <= 1 for t in tests["tests"])


def _copy_study(study: Path, dst: Path) -> Path:
    shutil.copytree(study.parent, dst)
    return dst / "manifest.csv"


def test_rerun_skips_finished_and_redoes_changed(study, client, tmp_path):
    manifest = _copy_study(study, tmp_path / "study")
    out = tmp_path / "out"
    first = run_batch([manifest], out, client=client)
    assert first.n_done == 4 and first.n_reused == 0
    before = {p: p.stat().st_mtime_ns for p in out.glob("L*/process/*")}
    tables = (out / "batch_summary.csv").read_bytes()

    again = run_batch([manifest], out, client=client)
    assert again.n_done == 0 and again.n_reused == 4 and again.n_failed == 1
    assert {p: p.stat().st_mtime_ns for p in out.glob("L*/process/*")} == before
    summary = pd.read_csv(out / "batch_summary.csv")
    assert summary["reused"].all()
    first_summary = pd.read_csv(_io.BytesIO(tables)).drop(columns="reused")
    pd.testing.assert_frame_equal(summary.drop(columns="reused"), first_summary)

    # new input bytes for L1 (another tube), a changed spindle file for L2: only those rerun
    s = make_synthetic_stack("straight", shape=SHAPE, voxel_size_um=VOXEL, angle_deg=70.0, seed=7)
    write_stack_tiff(manifest.parent / "lung1" / "stack.tif", s.image, voxel_size_um=VOXEL)
    sp = pd.read_csv(manifest.parent / "lung2" / "spindles.csv").iloc[:6]
    write_csv(sp, manifest.parent / "lung2" / "spindles.csv")
    third = run_batch([manifest], out, client=client)
    assert third.n_done == 2 and third.n_reused == 2
    summary = pd.read_csv(out / "batch_summary.csv").set_index("id")
    assert summary["reused"].to_dict() == {"L0": True, "L1": False, "L2": False, "L3": True}
    assert summary.loc["L2", "n_spindles"] == 6
    record = json.loads((out / "L1" / "batch_record.json").read_text())
    assert record["input_sha256"] == content_sha256(manifest.parent / "lung1" / "stack.tif")

    # a damaged output is not a complete result, nor one of another airwayimg version
    (out / "L3" / "process" / "axis.csv").write_text("station\n")
    rec_path = out / "L0" / "batch_record.json"
    rec = json.loads(rec_path.read_text())
    rec_path.write_text(json.dumps({**rec, "airwayimg_version": "0.0.1"}))
    fourth = run_batch([manifest], out, client=client)
    assert fourth.n_done == 2 and fourth.n_reused == 2
    assert fourth.summary.set_index("id")["reused"].to_dict() == {
        "L0": False, "L1": True, "L2": True, "L3": False}
    assert len(pd.read_csv(out / "L3" / "process" / "axis.csv")) > 10
    assert json.loads(rec_path.read_text())["airwayimg_version"] == rec["airwayimg_version"]

    # other parameters: every stack is redone
    params = ReconstructionParams()
    params = replace(params, axis=replace(params.axis, spacing_um=3.0))
    fifth = run_batch([manifest], out, client=client, params=params)
    assert fifth.n_done == 4 and fifth.n_reused == 0


def test_inputs_share_a_file_name(study, client, tmp_path):
    """Folders and globs without a manifest: stacks named stack.tif get distinct folders."""
    root = study.parent
    out = tmp_path / "out"
    res = run_batch([root / "lung0", str(root / "lung[12]" / "*.tif")], out, client=client)
    assert res.ok and res.n_done == 3
    assert res.summary["id"].tolist() == ["lung0_stack", "lung1_stack", "lung2_stack"]
    assert res.summary["path"].tolist() == [
        str((root / f"lung{i}" / "stack.tif").resolve()) for i in range(3)]
    assert len(res.angles) == 0
    assert json.loads((out / "batch_tests.json").read_text()) == {"group_column": None,
                                                                 "tests": []}


def test_cli_batch_exit_status_and_progress(study, tmp_path, capsys):
    root = study.parent
    out = tmp_path / "out"
    rc = main(["batch", str(root / "lung0" / "stack.tif"), str(root / "bad" / "stack.tif"),
               "--out", str(out), "--workers", "2"])
    cap = capsys.readouterr()
    assert rc == 1  # ran, but a stack failed
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("batch: ")]
    assert len(lines) == 2 and {ln.split()[1] for ln in lines} == {"1/2", "2/2"}
    assert "airwayimg batch: bad_stack failed: " in cap.err
    assert "1 processed, 0 unchanged (earlier result reused), 1 failed" in cap.out
    rc = main(["batch", str(root / "lung0" / "stack.tif"), "--out", str(out), "--workers",
               "1", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0 and cap.out == "" and cap.err == ""


# ----------------------------------------------------------------------------- no cluster
def test_unique_names(tmp_path):
    for rel in ("a/lung1/stack.tif", "a/lung2/stack.tif", "b/lung1/stack.tif",
                "c/E12.5.ome.tif"):
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"")
    frame = collect_stacks([tmp_path / "a", tmp_path / "b", tmp_path / "c"])
    assert frame["id"].tolist() == ["a_lung1_stack", "lung2_stack", "b_lung1_stack", "E12.5"]
    # the same file named twice is one stack
    twice = collect_stacks([tmp_path / "c" / "E12.5.ome.tif", str(tmp_path / "c" / "*.tif")])
    assert twice["id"].tolist() == ["E12.5"]


def test_slice_folder_is_one_stack(tmp_path):
    from airwayimg.io import write_slice_folder

    write_slice_folder(tmp_path / "lung" / "slices", np.zeros((3, 8, 8), np.uint8))
    frame = collect_stacks([tmp_path / "lung"])
    assert frame["path"].tolist() == [str((tmp_path / "lung" / "slices").resolve())]
    assert frame["id"].tolist() == ["slices"]


@pytest.mark.parametrize(
    "text, match",
    [
        ("file,genotype\na.tif,wt\n", "no 'path' column"),
        ("path,genotype\n", "lists no stacks"),
        ("path,id\na.tif,x\nb.tif,X\n", "used twice"),
        ("path,id\na.tif,../x\n", "cannot be a folder name"),
        ("path,voxel_size_z,voxel_size_y\na.tif,2,0.8\n", "not voxel_size_x"),
        ("path,voxel_size_z,voxel_size_y,voxel_size_x\na.tif,2,,0.8\n", "only some"),
        ("path,voxel_size_z,voxel_size_y,voxel_size_x\na.tif,2,-1,0.8\n", "positive"),
        ("path,channel\na.tif,1.5\n", "channel must be an integer"),
        ("path,genotype\n,wt\n", "line 2 has no path"),
    ],
)
def test_bad_manifest(tmp_path, text, match):
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(ParameterError, match=match):
        collect_stacks([tmp_path / "m.csv"])


def test_bad_inputs_exit_2_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["batch", str(tmp_path / "missing.tif"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["batch", str(tmp_path / "*.tif"), "--out", str(out)]) == 2
    assert "matches no stack" in capsys.readouterr().err
    (tmp_path / "m.csv").write_text("path,genotype\na.tif,wt\n")
    assert main(["batch", str(tmp_path / "m.csv"), "--out", str(out), "--group", "sex"]) == 2
    assert "--group 'sex' is not a manifest column (columns: genotype)" in (
        capsys.readouterr().err)
    assert not out.exists()


def test_manifest_values(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "m.csv").write_text(
        "path,voxel_size_z,voxel_size_y,voxel_size_x,channel,spindles,age\n"
        "s1.tif,2,0.8,0.8,1,sp.csv,12.5\n"
        "../s2.tif,,,,,,13\n"
    )
    m = read_manifest(tmp_path / "sub" / "m.csv")
    assert m["path"].tolist() == [str((tmp_path / "sub" / "s1.tif").resolve()),
                                  str((tmp_path / "s2.tif").resolve())]
    assert m["voxel_size_um"].iloc[0] == (2.0, 0.8, 0.8) and m["voxel_size_um"].iloc[1] is None
    assert m["channel_index"].tolist()[0] == 1
    assert m["spindles_path"].iloc[0] == str((tmp_path / "sub" / "sp.csv").resolve())
    assert m.attrs["manifest_columns"][-1] == "age"


def test_group_tests_known_values():
    # two groups of three stacks, fully separated: exact Mann-Whitney p = 2 / C(6, 3) = 0.1
    summary = pd.DataFrame({"id": list("abcdef"), "g": ["x"] * 3 + ["y"] * 3,
                            "angle_to_axis_mean_deg": [10.0, 12, 14, 50, 60, 70],
                            "in_plane_angle_mean_deg": [1.0] * 6, "tilt_mean_deg": [1.0] * 6})
    angles = pd.DataFrame(columns=["id", "g", "angle_to_axis_deg", "in_plane_angle_deg",
                                   "tilt_deg"])
    t = group_tests(angles, summary, "g")
    mw = next(x for x in t["tests"] if x["angle"] == "angle_to_axis_deg"
              and x["test"].startswith("Mann-Whitney"))
    assert mw["unit"] == "stack" and mw["p_value"] == pytest.approx(0.1)
    ks = next(x for x in t["tests"] if x["angle"] == "angle_to_axis_deg"
              and "Kolmogorov" in x["test"])
    assert ks["statistic"] == 1.0
    assert not [x for x in t["tests"] if x["unit"] == "spindle"]  # no spindle rows
    # three groups: Kruskal-Wallis, and Holm-adjusted pairs (adjusted >= raw)
    summary["g"] = ["x", "x", "y", "y", "z", "z"]
    t3 = group_tests(angles, summary, "g")
    kinds = [x["test"] for x in t3["tests"] if x["angle"] == "angle_to_axis_deg"]
    assert kinds[0] == "Kruskal-Wallis H" and len(kinds) == 4
    pairs = [x for x in t3["tests"] if "Holm" in x["test"]]
    assert all(x["p_value"] >= x["p_value_unadjusted"] for x in pairs)
    assert len(group_tests_frame(t3)) == len(t3["tests"])


def test_missing_dask_is_one_sentence(monkeypatch, tmp_path, study, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(MissingDependencyError, match=r"pip install 'airwayimg\[dask\]'"):
        run_batch([study.parent / "lung0" / "stack.tif"], tmp_path / "o")
    rc = main(["batch", str(study.parent / "lung0" / "stack.tif"), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "airwayimg batch needs distributed, which is not installed" in err
    assert not (tmp_path / "o").exists()


def test_zarr_folder_is_one_stack_and_hashed_whole(tmp_path):
    z = tmp_path / "lungs" / "lung1.zarr"
    (z / "0" / "0").mkdir(parents=True)
    (z / ".zattrs").write_text("{}")
    (z / "0" / ".zarray").write_text("{}")
    (z / "0" / "0" / "0").write_bytes(b"chunk")
    (tmp_path / "lungs" / "lung2.tif").write_bytes(b"")
    frame = collect_stacks([tmp_path / "lungs"])
    assert frame["id"].tolist() == ["lung1", "lung2"]
    before = content_sha256(z)
    (z / "0" / "0" / "0").write_bytes(b"chunk2")
    assert content_sha256(z) != before
    (z / "0" / "0" / "0").write_bytes(b"chunk")
    assert content_sha256(z) == before
    (z / "0" / ".zarray").write_text('{"a": 1}')  # metadata counts too (hidden file)
    assert content_sha256(z) != before


def test_slice_folder_hash_follows_slices(tmp_path):
    from airwayimg.io import write_slice_folder

    d = write_slice_folder(tmp_path / "s", np.arange(3 * 4 * 4, dtype=np.uint8).reshape(3, 4, 4))
    before = content_sha256(d)
    (d / "notes.txt").write_text("not a slice")
    assert content_sha256(d) == before  # read_stack ignores it, so does the hash
    (d / "z2.bmp").rename(d / "z3.bmp")
    assert content_sha256(d) != before

"""The branched benchmark's quick set on truth masks: every target on every stack.

``benchmarks/bench_branched.py --quick --mask truth`` scores our axis tree on four
Y-branches that span both of its stack sets (the three voxel classes and a 1.2 x 3 um
one, a wide daughter of 0.88 at 36 degrees whose outer skeleton forks far up the bud),
against the analytic truth tree.
"""

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_branched.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_branched", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_sets_span_the_claimed_ranges(bench):
    for name in bench.SETS["all"]:
        kw = bench.stack_params(name)
        assert 35.0 <= kw["branch_angle_deg"] <= 70.0
        assert 0.6 <= kw["branch_ratio"] <= 0.9
    assert set(bench.QUICK) <= set(bench.SETS["all"])
    assert {bench.stack_params(n)["voxel_size_um"] for n in bench.SETS["wide"]} - {
        bench.stack_params(n)["voxel_size_um"] for n in bench.SETS["old"]}


def test_quick_set_meets_every_target_on_truth_masks(bench, tmp_path, capsys):
    out = tmp_path / "rows.json"
    assert bench.main(["--quick", "--mask", "truth", "--no-peer", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["stack"] for r in rows] == bench.QUICK
    for row in rows:
        assert "error" not in row, row
        missed = [k for k, ok in bench.TARGETS.items() if not ok(row)]
        assert not missed, (row["stack"], missed, row)

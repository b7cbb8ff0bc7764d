"""Every script in sweeps/ runs in --smoke mode (so the scripts cannot rot).

The figure scripts and the benchmarks that compile the most are marked slow
(`python -m pytest -m slow`; the 1D figures take 10-15 s each, bench_goal 87 s,
bench_ab's jvp run 77 s, by `--durations` on a 2-core machine), so that the
default run stays under 5 minutes; `.ci/run` runs them in a second pass after
README's test command.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
FAST = ["bench_vector_field"]
SLOW = ["fig03", "fig04", "fig05", "fig06", "fig07", "fig08", "fig09", "fig10", "fig11",
        "bench_scaling", "bench_goal", "bench_core", "bench_grad_parts",
        "bench_stacks"]  # fmt: skip


def _run(name, tmp_path):
    args = [sys.executable, str(SWEEPS / f"{name}.py"), "--smoke"]
    if name.startswith("fig") or name == "bench_scaling":
        args += ["--out", str(tmp_path)]
    res = subprocess.run(args, capture_output=True, text=True, cwd=SWEEPS, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


@pytest.mark.parametrize(
    "name", FAST + [pytest.param(n, marks=pytest.mark.slow) for n in SLOW]
)
def test_script_smoke(name, tmp_path):
    out = _run(name, tmp_path)
    if name.startswith("fig"):
        pngs = list(tmp_path.glob("*.png"))
        assert pngs, "no figure written"
        assert all(p.stat().st_size > 10_000 for p in pngs)
    if name in ("fig03", "fig05", "fig07", "fig09", "fig10"):
        summary = json.loads(out[out.index("{") :])
        assert summary["failed_lanes"] == 0
    if name == "bench_scaling":
        rows = json.loads((tmp_path / "scaling.json").read_text())
        assert set(rows) == {"granules", "horizon_1", "horizon_3", "F0"}
        for study in rows.values():
            for _, r in study:
                assert r["residual"] < 1e-7 and r["steps"] > 0 and r["peak_MiB"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("run", ["simulate", "jvp"])
def test_bench_ab_smoke(run):
    """The in-process A/B benchmark imports a git revision beside the tree;
    `--run jvp` also times `simulate` and prints the ratio to it."""
    res = subprocess.run(
        [sys.executable, str(SWEEPS / "bench_ab.py"), "HEAD", "--smoke", "--run", run],
        capture_output=True, text=True, cwd=SWEEPS, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert "new / base: time x" in res.stdout
    assert ("jvp / simulate: base x" in res.stdout) == (run == "jvp"), res.stdout


@pytest.mark.slow
def test_bench_ensemble_smoke():
    """The ensemble benchmark prints one line per tolerance."""
    res = subprocess.run(
        [sys.executable, str(SWEEPS / "bench_ensemble.py"), "lawson5", "1e-8,1e-9",
         "--smoke"],
        capture_output=True, text=True, cwd=SWEEPS, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("lawson5 tol") == 2, res.stdout


@pytest.mark.slow
def test_layout_reading_smoke(tmp_path):
    """The layout-reading study (studies/) writes one cell per reading, each
    in Table 4's container (~45 s on a loaded 2-core machine: slow)."""
    out = tmp_path / "layout.json"
    script = SWEEPS.parent / "studies" / "layout_reading.py"
    res = subprocess.run(
        [sys.executable, str(script), "--smoke", "--out", str(out)],
        capture_output=True, text=True, cwd=script.parent, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    rows = json.loads(out.read_text())
    assert set(rows) == {"meta", "n3_groove", "n3_touching", "n3_lattice"}
    sizes = {(r["geometry_m"]["d1"], r["geometry_m"]["d2"]) for k, r in rows.items()
             if k != "meta"}  # fmt: skip
    assert len(sizes) == 1
    for k, r in rows.items():
        if k != "meta":
            assert r["failed"] == 0 and r["energy_residual_max"] < 1e-7

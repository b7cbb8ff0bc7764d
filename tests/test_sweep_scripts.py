"""Every script in sweeps/, benchmarks/ and studies/ runs in --smoke mode (so
the scripts cannot rot).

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

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = [ROOT / "sweeps", ROOT / "benchmarks", ROOT / "studies"]


def script(name: str) -> Path:
    """The script `name`.py in whichever of the script folders holds it."""
    for folder in FOLDERS:
        if (folder / f"{name}.py").exists():
            return folder / f"{name}.py"
    raise FileNotFoundError(f"{name}.py is in none of {[f.name for f in FOLDERS]}")


FAST = ["bench_vector_field"]
SLOW = ["fig03", "fig04", "fig05", "fig06", "fig07", "fig08", "fig09", "fig10", "fig11",
        "bench_scaling", "bench_goal", "bench_core", "bench_grad_parts",
        "bench_stacks", "bench_sweep", "bench_lanes", "gradient_growth",
        "convergence"]  # fmt: skip


def _run(name, tmp_path):
    path = script(name)
    args = [sys.executable, str(path), "--smoke"]
    if name.startswith("fig") or name in ("bench_scaling", "gradient_growth"):
        args += ["--out", str(tmp_path)]
    res = subprocess.run(args, capture_output=True, text=True, cwd=path.parent, timeout=900)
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
        [sys.executable, str(script("bench_ab")), "HEAD", "--smoke", "--run", run],
        capture_output=True, text=True, cwd=ROOT / "benchmarks", timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert "new / base: time x" in res.stdout
    assert ("jvp / simulate: base x" in res.stdout) == (run == "jvp"), res.stdout


@pytest.mark.slow
def test_bench_ensemble_smoke():
    """The ensemble benchmark prints one line per tolerance."""
    res = subprocess.run(
        [sys.executable, str(script("bench_ensemble")), "lawson5", "1e-8,1e-9",
         "--smoke"],
        capture_output=True, text=True, cwd=ROOT / "benchmarks", timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("lawson5 tol") == 2, res.stdout


def test_every_script_has_a_smoke_test():
    """A script that no test runs rots: each one in the script folders is
    named by a test (here, or in the test file of the feature it measures)."""
    tests = "".join(p.read_text() for p in (ROOT / "tests").glob("test_*.py"))
    scripts = [p for f in FOLDERS for p in f.glob("*.py") if not p.name.startswith("_")]
    assert len(scripts) > 20
    missing = [
        p.name for p in scripts if f'"{p.stem}"' not in tests and p.name not in tests
    ]
    assert not missing, f"scripts no test runs: {missing}"


@pytest.mark.slow
def test_layout_reading_smoke(tmp_path):
    """The layout-reading study (studies/) writes one cell per reading, each
    in Table 4's container (~45 s on a loaded 2-core machine: slow)."""
    out = tmp_path / "layout.json"
    path = script("layout_reading")
    res = subprocess.run(
        [sys.executable, str(path), "--smoke", "--out", str(out)],
        capture_output=True, text=True, cwd=path.parent, timeout=900,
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

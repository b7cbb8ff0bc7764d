"""The work-precision benchmark's smoke run and the accuracy claims it rests on.

Runs `benchmarks/work_precision.py --smoke --out TMP` in a subprocess (about 40 s on
the 2-core CI machine) and checks, from its JSON output:

- physics cross-check: the independent numpy/numba implementation of the model
  (`benchmarks/_baselines.py`, written from the paper, sharing no code with
  pidjax) agrees with pidjax on the PS velocity over the first 0.2 s of the
  1-granule Config 1, 5 kN case, and over the first 0.1 s of the 3-granule 2D
  case with friction, and on the final dissipation ledger;
- the energy residuals reported for every method are below stated bounds;
- the table and the figure are written.

Measured when the bounds were set (smoke run): scipy DOP853 rtol 1e-13 on
the independent model vs pidjax lawson5 tol 1e-13: 4e-9 to 1.4e-8 (1 granule,
0.2 s, pidjax at commits e3df124 and ff3720e); DOP853 rtol 1e-12 vs pidjax:
2.3e-9 (3 granules, 0.1 s, lawson5 tol 1e-13 at e3df124) and 2.7e-9 (dopri8
tol 1e-11 at ff3720e, whose lawson5 fails there); the paper's RK4 (dt2 = 3e-8
s): 9.7e-7 and 7.9e-7 (its error comes from stepping across each contact
onset, where the delta^(1/4) damping is not smooth, with fixed steps). The
bounds leave a factor >= 7 of margin.

`test_pidjax_tight_tolerances_succeed_in_2d` guards a regression seen at
commit ff3720e: its controller treated a contact at exactly zero overlap as
closed, and the 3-granule stack's bottom row rests on the floor at zero overlap
with a vanishing separation rate, so every step was clipped to a learned exit
step (max_steps_reached at tol <= 1e-10 within 0.1 s, dt_min_reached at 1e-9
over 2 s). Fixed in 8cd9489 ("resting touches left to error control").
"""

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("numba")
pytest.importorskip("scipy")

# The benchmark's smoke run takes ~40 s of a 2-core default run: slow, and run
# by `.ci/run`'s second pass.
pytestmark = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "benchmarks", "work_precision.py")

# Velocity agreement, max |z' - z'_pidjax| / max |z'_pidjax| over the window.
VEL_TIGHT = 1e-7  # scipy DOP853 on the independent model, pidjax at tol <= 1e-11
VEL_LOOSE = 1e-4  # the same, where pidjax only succeeded at a looser tol
VEL_RK4 = 1e-5  # the paper's RK4 on the independent model
LEDGER_REL = 1e-6  # final W_vis, W_f, W_PS, E_in, relative
# Energy residual bounds by method (smoke horizons).
RESIDUAL_BOUNDS = {
    "pidjax lawson5 tol=1e-09": 1e-6,
    "pidjax lawson5 tol=1e-11": 1e-9,
    "paper RK4 (numba)": 1e-8,
    "scipy DOP853": 1e-4,
    "scipy LSODA": 1e-4,
}
REFERENCE_RESIDUAL = 1e-10


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("wp")
    proc = subprocess.run(
        [sys.executable, SCRIPT, "--smoke", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    with open(out / "work_precision.json") as fh:
        return out, json.load(fh), proc.stdout


def test_outputs_written(smoke):
    out, res, stdout = smoke
    assert (out / "work_precision.png").stat().st_size > 10_000
    md = (out / "work_precision.md").read_text()
    assert "| method | setting | median wall s |" in md
    assert "paper RK4" in md and "scipy DOP853" in md and "pidjax lawson5" in md
    assert "| pidjax lawson5 | tol=1e-09 |" in stdout  # the table is printed too
    assert [c["case"]["key"] for c in res["cases"]] == ["g1c1_5k", "g3_5k"]


@pytest.mark.parametrize("key", ["g1c1_5k", "g3_5k"])
def test_independent_implementation_agrees_with_pidjax(smoke, key):
    _, res, _ = smoke
    d = res["crosscheck"][key]
    tight = [v for k, v in d.items() if k.startswith("scipy DOP853")]
    assert len(tight) == 1
    bound = VEL_TIGHT if d["pidjax_tol"] <= 1e-11 else VEL_LOOSE
    assert tight[0]["vel_err"] < bound, d
    assert d["paper RK4"]["vel_err"] < VEL_RK4, d
    for name in ("W_vis", "W_PS", "E_in") + (("W_f",) if key == "g3_5k" else ()):
        assert d[f"{name}_rel_diff"] < LEDGER_REL, (name, d)
    assert d["pidjax_residual"] < REFERENCE_RESIDUAL


def test_energy_residuals_below_bounds(smoke):
    """Every run that succeeded is below its method's bound; 1D runs all succeed."""
    _, res, _ = smoke
    seen = set()
    for case in res["cases"]:
        assert case["reference"]["residual"] < REFERENCE_RESIDUAL
        for row in case["rows"]:
            if case["case"]["granules"] == 1 or not row["method"].startswith("pidjax"):
                assert row["ok"], row
            if not row["ok"]:
                continue
            name = f"{row['method']} {row['setting']}"
            bound = next(
                (b for k, b in RESIDUAL_BOUNDS.items() if name.startswith(k)), None
            )
            assert bound is not None, f"no stated bound for {name}"
            assert row["residual"] < bound, (case["case"]["key"], name, row["residual"])
            seen.add(next(k for k in RESIDUAL_BOUNDS if name.startswith(k)))
    assert seen == set(RESIDUAL_BOUNDS)


def test_pidjax_tight_tolerances_succeed_in_2d(smoke):
    _, res, _ = smoke
    case = next(c for c in res["cases"] if c["case"]["key"] == "g3_5k")
    assert case["reference"]["label"] == "pidjax lawson5 tol=1e-13"
    assert all(r["ok"] for r in case["rows"]), [r["setting"] for r in case["rows"]]
    assert res["crosscheck"]["g3_5k"]["pidjax_tol"] == 1e-13


def test_reference_and_chaos_floor_are_consistent(smoke):
    """The reference's own error (dopri8 at the same tol) is far below the
    velocity errors the benchmark reports for the baselines."""
    _, res, _ = smoke
    for case in res["cases"]:
        chk = case["reference_check"]["vel_err"]
        assert chk < 1e-7, case["case"]["key"]
        rk4 = [r for r in case["rows"] if r["method"].startswith("paper RK4")]
        assert all(r["vel_err"] > 10 * chk for r in rk4)
        assert case["floor"]["vel_err"] < 1e-6

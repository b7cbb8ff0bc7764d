"""The optimiser's answer: the design with its unit, J re-measured there with a
standard error, a convergence verdict, where it started; the JSON and the
printed summary say the same; the history figure labels units and errors."""

import contextlib
import io
import json

import numpy as np
import pytest

import pidjax
from pidjax.cli import main
from pidjax.plotting import design_history

# At 100 N the PS moves by ~0.05 mm (impulse 2 F0 t0 / pi over 18.8 kg at
# 63 rad/s), far inside the paper's 0.4 mm clearance: no impact in 1 s, so the
# PID dissipates nothing at every sampled design. J = 0, its gradient 0, and
# Adam does not move.
ARGV = ["optimize", "--granules", "1", "--F0", "100", "--steps", "2", "--pairs", "2",
        "--t-end", "1", "--verify", "2"]  # fmt: skip


@pytest.fixture(scope="module")
def answer(tmp_path_factory):
    root = tmp_path_factory.mktemp("opt")
    hist_path = root / "h.json"
    buf = io.StringIO()  # capsys is function-scoped
    with contextlib.redirect_stdout(buf):
        rc = main([*ARGV, "--json", "--out", str(hist_path)])
    assert rc == 0
    return json.loads(buf.getvalue()), pidjax.DesignHistory.load(hist_path), root


def test_json_gives_the_design_with_units_and_the_remeasured_value(answer):
    out, hist, _ = answer
    assert out["design"] == {"d0": pytest.approx(4e-4, rel=1e-12)}  # did not move
    assert out["design_units"] == "m" and out["objective_units"] == "%"
    assert out["design"]["d0"] == pytest.approx(out["final"][0], rel=1e-15)
    assert out["value"] == 0.0 and out["value_se"] == 0.0  # no impact: r_pid = 0
    assert out["value_runs"] == 4  # 2 x --verify, fresh runs
    assert out["grad"] == {"d0": 0.0} and out["grad_from"] == "answer"
    assert out["start_from"] == "paper" and out["start"] == [pytest.approx(4e-4)]
    # last_value belongs to the design before the last update: said so.
    assert out["last_value_design"]["d0"] == pytest.approx(hist.design[-1, 0])
    assert out["converged"] is True and out["verdict"].startswith("converged")
    assert out["simulations"] == 2 * 2 * 2  # steps x 2 pairs (verification apart)
    # The history file holds the same answer.
    assert hist.answer["value"] == out["value"]
    assert hist.answer["convergence"]["verdict"] == out["verdict"]


def test_printed_summary_says_what_the_json_says(answer, capsys):
    out, _, root = answer
    assert main([*ARGV, "--out", str(root / "h2.json")]) == 0
    text = capsys.readouterr().out
    assert "answer: d0 = 0.4 mm (started at d0 = 0.4 mm, the paper's design)" in text
    assert "smoothed r_pid (sigma 5 %) there: 0 +- 0 % (4 fresh runs)" in text
    assert f"verdict: {out['verdict']}" in text


def _history(grad, grad_se, design, *, maximize=True, bounds=((1e-3, 4e-2),)):
    """A synthetic single-parameter record (steps = len(design) - 1 updates)."""
    design = np.asarray(design, dtype=float)[:, None]
    steps = design.shape[0] - 1
    return pidjax.DesignHistory(
        objective="r_pid", maximize=maximize, params=("d0",), bounds=np.array(bounds),
        design=design[:-1], value=np.full(steps, 50.0), value_se=np.full(steps, 1.0),
        grad=np.full((steps, 1), grad), grad_se=np.full((steps, 1), grad_se),
        grad_norm=np.full(steps, abs(grad)), simulations=8.0 * np.arange(1, steps + 1),
        failed=np.zeros(steps), final=design[-1],
        settings={"sigma": 0.05, "select_last": 3, "start": [design[0, 0]]},
    )  # fmt: skip


def test_verdict_from_gradient_significance_and_recent_change():
    still = [1e-2] * 7
    # Mean of 3 steps' gradients 10 +- 2/sqrt(3) (each 10 +- 2): z = 8.7.
    c = _history(10.0, 2.0, still).convergence()
    assert c["grad_z"][0] == pytest.approx(10 / (2 / np.sqrt(3)))
    assert not c["converged"] and "still significant" in c["verdict"]
    # The same gradient pointing out of the box at its upper wall: converged there.
    c = _history(10.0, 2.0, [4e-2] * 7).convergence()
    assert c["converged"] and "upper wall" in c["verdict"] and c["at_wall"] == ["hi"]
    # Minimising, the same gradient at the upper wall points into the box.
    assert not _history(10.0, 2.0, [4e-2] * 7, maximize=False).convergence()["converged"]
    # No significant gradient but the design grew 10 % over the last 3 updates.
    moving = [1e-2, 1e-2, 1e-2, 1e-2, 1.03e-2, 1.06e-2, 1.1e-2]
    c = _history(0.5, 2.0, moving).convergence()
    assert c["design_change"][0] == pytest.approx(np.log(1.1))
    assert not c["converged"] and "still moves" in c["verdict"]
    # Neither: converged.
    c = _history(0.5, 2.0, still).convergence()
    assert c["converged"] and c["grad_from"] == "last steps"
    # No standard error (one pair): no verdict either way.
    c = _history(0.5, np.nan, still).convergence()
    assert not c["converged"] and c["verdict"].startswith("undetermined")


def test_history_figure_labels_units_errors_and_readable_ticks():
    h = _history(-3.0, 1.0, np.geomspace(1e-2, 2e-2, 21))  # J falls as d0 grows
    fig = design_history(h)
    a, _, c = fig.axes[:3]
    assert "[%]" in a.get_ylabel() and "[%]" in c.get_ylabel()
    assert c.containers, "the gradient panel draws error bars"
    ys = np.concatenate(
        [line.get_ydata() for line in c.get_lines() if len(line.get_ydata())]
    )
    assert np.any(ys == -3.0) and c.get_yscale() == "linear"  # signed, not |g|
    fig.canvas.draw()
    top = next(x for x in a.child_axes if x.get_xlabel().startswith("simulations"))
    boxes = [t.get_window_extent() for t in top.get_xticklabels() if t.get_text()]
    assert len(boxes) >= 3
    for b1, b2 in zip(boxes, boxes[1:]):
        assert b1.x1 < b2.x0, "top-axis tick labels overlap"
    labels = [t.get_text() for t in top.get_xticklabels() if t.get_text()]
    assert len(set(labels)) == len(labels)

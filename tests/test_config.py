"""`RunConfig` (one set of run settings, one validation path) and `RESULTS`
(diffrax's result codes extended with pidjax's own). Nothing here solves."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pidjax
from pidjax import _config
from pidjax._results import (
    INVALID_INPUT,
    OWN_CODE_BASE,
    as_results,
    code_names,
    result_message,
    result_name,
    stored_code,
)


def test_defaults_are_the_documented_ones():
    cfg = pidjax.RunConfig()
    # The paper's half-sine lasts 1 ms; the rest as documented on the fields.
    assert cfg.t0 == 1e-3 and cfg.fs == 2000.0 and cfg.tol == 1e-9
    assert (cfg.solver, cfg.envelope, cfg.decay) == ("lawson5", "energy", "last")
    assert cfg.entry_fraction == 0.05 and cfg.dtmin == 1e-14
    assert cfg.max_steps == 4_000_000 and cfg.max_output_bytes == 2**31


@pytest.mark.parametrize(
    "settings, message",
    [
        (dict(t0=0.0), "t0 must be finite and positive, got 0.0"),
        (dict(t0=float("nan")), "t0 must be finite and positive, got nan"),
        (dict(fs=-1.0), "fs must be finite and positive"),
        (dict(tol=1.0), r"tol must be below 1 \(a fraction\), got 1.0"),
        (dict(tol=-1e-9), "tol must be finite and positive"),
        (dict(entry_fraction=2.0), "entry_fraction must be below 1"),
        (dict(dtmin=float("inf")), "dtmin must be finite and positive, got inf"),
        (dict(max_steps=0), "max_steps must be a positive integer >= 1, got 0"),
        (dict(max_steps=True), "max_steps must be a positive integer, got True"),
        (dict(solver="euler"), "solver must be one of"),
        (dict(envelope="rms"), "envelope must be one of"),
        (dict(decay="middle"), "decay must be 'last' or 'first'"),
        (dict(max_output_bytes=0.0), "max_output_bytes must be a positive number"),
        (dict(tol=np.ones(2)), r"tol must be a scalar, got shape \(2,\)"),
        (dict(fs=np.ones(2)), r"fs must be a scalar, got shape \(2,\)"),
        (dict(t0=None), "t0 must be a number, got None"),
        (dict(max_steps=np.array(3)), "max_steps must be a positive integer"),
    ],
)
def test_a_bad_setting_is_a_value_error_naming_it(settings, message):
    with pytest.raises(ValueError, match=message):
        pidjax.RunConfig(**settings)


VALUES = [-1.0, 0.0, 1e-14, 0.05, 0.5, 1.0, 3.0, np.inf, -np.inf, np.nan]


@pytest.mark.parametrize("name", [name for name, _ in _config.TRACEABLE])
def test_traced_checks_are_the_concrete_ones(name):
    # One rule per setting: a value is flagged in the compiled run exactly
    # when RunConfig refuses it concretely.
    index = [n for n, _ in _config.TRACEABLE].index(name)
    base = {n: getattr(_config.DEFAULT, n) for n, _ in _config.TRACEABLE}

    @jax.jit
    def flags(x):
        return jnp.stack(_config.traced_flags(**{**base, name: x}))

    for v in VALUES:
        try:
            pidjax.RunConfig(**{name: v})
            refused = False
        except ValueError:
            refused = True
        flagged = np.asarray(flags(jnp.asarray(v)))
        assert bool(flagged[index]) == refused, (name, v)
        assert not np.any(np.delete(flagged, index)), (name, v)


def test_a_traced_setting_passes_construction():
    out = jax.jit(lambda t: jnp.stack(pidjax.RunConfig(tol=t).traced_flags()))(2.0)
    assert np.asarray(out).tolist() == [False, True, False, False]


def test_keywords_override_the_config():
    cfg = pidjax.RunConfig(tol=1e-10, solver="lawson8")
    both = _config.resolve(cfg, fs=4000.0, tol=_config.UNSET)
    assert (both.tol, both.solver, both.fs) == (1e-10, "lawson8", 4000.0)
    assert _config.resolve(None) is _config.DEFAULT
    # An explicit None is a value, refused as such, not "unset".
    with pytest.raises(ValueError, match="solver must be one of"):
        _config.resolve(cfg, solver=None)
    with pytest.raises(TypeError, match="no settings"):
        cfg.replace(t_end=1.0)
    with pytest.raises(TypeError, match="config must be a pidjax.RunConfig"):
        _config.resolve({"tol": 1e-9})


def test_simulate_and_run_lanes_read_the_config():
    # Refused before anything compiles: t_end must exceed the config's t0,
    # and a keyword replaces the config's value.
    scene = pidjax.paper_scene(1)
    msg = r"t_end = 0.01 s must exceed the shock duration t0 = 0.02 s"
    with pytest.raises(ValueError, match=msg):
        pidjax.simulate(scene, F0=1e3, t_end=0.01, config=pidjax.RunConfig(t0=0.02))
    with pytest.raises(ValueError, match=msg):
        pidjax.simulate(scene, F0=1e3, t_end=0.01, t0=0.02, config=pidjax.RunConfig())
    lanes = pidjax.stack_scenes([scene, scene])
    with pytest.raises(ValueError, match=msg):
        pidjax.run_lanes(lanes, [1e3, 2e3], t_end=0.01, config=pidjax.RunConfig(t0=0.02))
    with pytest.raises(ValueError, match=msg):
        pidjax.sweep(scene, [1e3], t_end=0.01, config=pidjax.RunConfig(t0=0.02))
    with pytest.raises(ValueError, match="tol must be below 1"):
        pidjax.simulate(scene, F0=1e3, t_end=0.1, tol=1.5)


def test_optimiser_problem_holds_the_config():
    from pidjax._design import _Problem

    kw = dict(objective="r_pid", params=("d0",), F0=5e3, sigma=0.05, bounds=None,
              fixed=None)  # fmt: skip
    prob = _Problem(1, run_kw=dict(t_end=2.0, tol=_config.UNSET, mode="vmap"),
                    config=pidjax.RunConfig(tol=1e-10, fs=500.0), **kw)  # fmt: skip
    assert (prob.t_end, prob.run_config.tol, prob.run_config.fs) == (2.0, 1e-10, 500.0)
    assert prob.batch_kw == {"mode": "vmap"}
    # The history records t_end, tol and every setting that is not a default.
    assert prob.run_kw == {"t_end": 2.0, "tol": 1e-10, "fs": 500.0, "mode": "vmap"}
    plain = _Problem(1, run_kw=dict(t_end=2.0, tol=_config.UNSET), **kw)
    assert plain.run_kw == {"t_end": 2.0, "tol": 1e-9}


def test_cli_defaults_are_the_config_defaults():
    from pidjax.cli import build_parser

    cfg = pidjax.RunConfig()
    for argv in (["run"], ["sweep", "--out", "x"], ["plateau"]):
        args = build_parser().parse_args(argv)
        assert (args.t0, args.fs, args.tol, args.solver, args.envelope) == (
            cfg.t0, cfg.fs, cfg.tol, cfg.solver, cfg.envelope
        )  # fmt: skip
    assert build_parser().parse_args(["optimize"]).tol == cfg.tol


# --------------------------------------------------------------------------
# Result codes


def test_results_extend_diffrax_results_with_stable_codes():
    assert issubclass(pidjax.RESULTS, diffrax.RESULTS)
    names = code_names()
    for name, code in ((n, c) for c, n in names.items() if c < OWN_CODE_BASE):
        item = getattr(diffrax.RESULTS, name)
        # diffrax's items keep diffrax's own integer codes.
        assert int(stored_code(item)) == code == int(item._value)
        assert int(stored_code(as_results(item))) == code
        assert result_name(item) == result_name(code) == name
        assert pidjax.RESULTS[as_results(item)] == diffrax.RESULTS[item]
    assert INVALID_INPUT == pidjax.INVALID_INPUT == 100
    assert names[INVALID_INPUT] == "invalid_input"
    assert result_name(pidjax.RESULTS.invalid_input) == "invalid_input"
    assert result_name(INVALID_INPUT + 1) == f"unknown({INVALID_INPUT + 1})"


def test_stored_code_under_jit():
    @jax.jit
    def code(bad):
        lane = as_results(diffrax.RESULTS.dt_min_reached)
        return stored_code(pidjax.RESULTS.where(bad, pidjax.RESULTS.invalid_input, lane))

    assert int(code(True)) == INVALID_INPUT
    assert result_name(int(code(False))) == "dt_min_reached"


def test_result_messages():
    assert result_message(0) == ""
    assert "maximum number of solver steps" in result_message(1)
    assert result_message(INVALID_INPUT).startswith("An input of the run is invalid")
    assert result_message(INVALID_INPUT + 1) == ""

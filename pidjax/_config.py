"""`RunConfig`: the settings of a run, written and validated once.

`simulate`, `run_lanes`, `sweep`, the optimiser and the CLI take the same run
settings (shock duration, output rate, tolerance, solver, step limits, the
reading of the measures). Their defaults, units and checks live here; each
entry point builds a `RunConfig` from its `config=` and keywords.

Validation has one path for concrete and traced values: each numeric setting
has a rule (`positive`, `fraction`), a predicate that runs on Python floats,
NumPy and JAX arrays alike. A concrete value that breaks it is a ValueError
at construction (`__check_init__`, as diffrax's `SaveAt`); a traced value
(inside jit / vmap / grad) is left to `traced_flags`, the same predicates
evaluated in the compiled run (`pidjax._run_checks._input_flags`).
"""

from __future__ import annotations

import math
import numbers

import equinox as eqx
import jax
import jax.numpy as jnp

SOLVERS = ("lawson5", "lawson8", "lawson85", "dopri5", "tsit5", "dopri8")
ENVELOPES = ("energy", "hilbert")
DECAYS = ("last", "first")

# Default ceiling on the estimated size of a run's sampled output (samples x
# channels x 8 bytes, `_run_checks._output_channels`): 2 GiB. The 10-s paper
# runs need 0.5-9 MB; a grid beyond this (say fs = 1e10 Hz) would exhaust
# memory after minutes of compiling and solving.
MAX_OUTPUT_BYTES = 2**31


class _Unset:
    """The default of a run keyword (`simulate(t0=UNSET, ...)`): the value of
    the `config` passed, or `RunConfig()`'s."""

    def __repr__(self):
        return "<the config's>"


UNSET = _Unset()


def _positive(x):
    """Finite and > 0 (False for NaN and inf); Python, NumPy or JAX."""
    return (x > 0) & (x < math.inf)


def _below_one(x):
    return x < 1


# rule -> the predicates a value must meet, each with its concrete message,
# and the message of the whole rule for a traced value.
_RULES = {
    "positive": ((_positive, "must be finite and positive"),),
    "fraction": (
        (_positive, "must be finite and positive"),
        (_below_one, "must be below 1 (a fraction)"),
    ),
}
_TRACED_RULE = {"positive": "must be finite and positive", "fraction": "must be in (0, 1)"}

# The settings that may be traced, with their rule, in the order of
# `traced_flags` (and of `_run_checks._INPUT_MESSAGES`).
TRACEABLE = (
    ("t0", "positive"),
    ("tol", "fraction"),
    ("entry_fraction", "fraction"),
    ("dtmin", "positive"),
)
TRACED_MESSAGES = tuple(f"{name} (traced) {_TRACED_RULE[rule]}" for name, rule in TRACEABLE)


def _scalar(name, value):
    """`float(value)`, or None if it is traced; ValueError if it is not a scalar."""
    try:
        ndim = jnp.ndim(value)
    except TypeError as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if ndim != 0:
        raise ValueError(
            f"{name} must be a scalar, got shape {jnp.shape(value)}: {value!r}"
        )
    try:
        return float(value)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return None  # traced: checked at run time (`traced_flags`)


def check_rule(name, value, rule):
    """`float(value)` if it meets `rule` ("positive" or "fraction"), None if it
    is traced (checked at run time); else a ValueError naming it."""
    if value is None:
        raise ValueError(f"{name} must be a number, got None")
    v = _scalar(name, value)
    if v is not None:
        for ok, message in _RULES[rule]:
            if not ok(v):
                raise ValueError(f"{name} {message}, got {value!r}")
    return v


def rule_flag(value, rule):
    """JAX boolean: True where `value` (concrete or traced) breaks `rule`."""
    x = jnp.asarray(value)
    ok = jnp.asarray(True)
    for pred, _ in _RULES[rule]:
        ok = ok & jnp.all(pred(x))
    return ~ok


def _require_finite_positive(name, value):
    """ValueError unless `value` is a finite positive scalar (traced: not checked)."""
    return check_rule(name, value, "positive")


def _require_fraction(name, value):
    """ValueError unless `value` is a scalar in (0, 1) (traced: not checked)."""
    return check_rule(name, value, "fraction")


def _require_count(name, value, minimum=1):
    """ValueError unless `value` is an integer >= minimum (bool is refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be a positive integer >= {minimum}, got {value!r}")
    return int(value)


def _check_max_output_bytes(value) -> float:
    """ValueError unless `value` is a positive number of bytes (inf allowed)."""
    v = _scalar("max_output_bytes", value)
    if v is None or not v > 0:
        raise ValueError(
            f"max_output_bytes must be a positive number [bytes], got {value!r}"
        )
    return v


def _concrete(name):
    """Converter of a static numeric setting: a ValueError naming it unless
    it is a concrete scalar (checked before equinox stores it as static)."""

    def convert(value):
        if value is None:
            raise ValueError(f"{name} must be a number, got None")
        v = _scalar(name, value)
        if v is None:
            raise ValueError(f"{name} must be a concrete number (it sets the sample grid)")
        return value if type(value) in (int, float) else v

    return convert


def _count(value):
    return _require_count("max_steps", value)


def _check_choice(name, value, choices):
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


class RunConfig(eqx.Module):
    """The settings of a run, shared by `simulate`, `run_lanes`, `sweep`, the
    optimiser (`optimize_container`, `smoothed_objective`,
    `smoothed_gradient`) and the CLI.

    Attributes:
        t0: shock duration [s], default 1e-3 (the paper's half-sine); may be
            traced (vmap / grad over it).
        fs: sampling rate of the returned series [Hz], default 2000; sets only
            the output grid (`pidjax._run_checks._check_run_args` on how it
            limits the measures). Concrete.
        tol: tolerance on the nondimensional local error [-], default 1e-9,
            in (0, 1); may be traced.
        solver: "lawson5" (default), "lawson8", "lawson85", "dopri5",
            "tsit5" or "dopri8" (`SOLVERS`; see `pidjax.simulate`).
        entry_fraction: first step into a contact, as a fraction of the Hertz
            contact time at the closing speed [-], default 0.05, in (0, 1);
            may be traced.
        dtmin: smallest step [s], default 1e-14; a run that needs a smaller
            one fails with `dt_min_reached`. May be traced.
        max_steps: step budget [-], default 4 000 000, a positive integer; a
            run that exhausts it fails with `max_steps_reached`.
        max_output_bytes: ceiling on the estimated sampled output [bytes],
            default `MAX_OUTPUT_BYTES` (2 GiB); inf allowed.
        envelope: PS envelope of the bandwidth where measures are computed
            (`run_lanes`, `sweep`, the CLI; `pidjax.metrics`): "energy"
            (default) or "hilbert".
        decay: which 1/e crossing the decay times read (`pidjax.metrics`):
            "last" (default) or "first".

    Raises:
        ValueError: at construction, a concrete bad value, naming the
            setting and the value (t0, dtmin finite and positive; fs finite,
            positive and concrete; tol, entry_fraction in (0, 1); max_steps a
            positive integer; solver, envelope, decay one of their choices).
            Traced values are checked in the compiled run (`traced_flags`).

    Example:
        >>> import pidjax
        >>> cfg = pidjax.RunConfig(tol=1e-10, solver="lawson8")
        >>> cfg.replace(fs=4000.0).fs, cfg.max_steps
        (4000.0, 4000000)
    """

    t0: float = 1e-3
    fs: float = eqx.field(default=2000.0, static=True, converter=_concrete("fs"))
    tol: float = 1e-9
    solver: str = eqx.field(default="lawson5", static=True)
    entry_fraction: float = 0.05
    dtmin: float = 1e-14
    max_steps: int = eqx.field(default=4_000_000, static=True, converter=_count)
    max_output_bytes: float = eqx.field(
        default=MAX_OUTPUT_BYTES, static=True, converter=_concrete("max_output_bytes")
    )
    envelope: str = eqx.field(default="energy", static=True)
    decay: str = eqx.field(default="last", static=True)

    def __check_init__(self):
        _check_choice("solver", self.solver, SOLVERS)
        for name, rule in TRACEABLE:
            check_rule(name, getattr(self, name), rule)
        check_rule("fs", self.fs, "positive")  # concrete: `_concrete`
        _check_max_output_bytes(self.max_output_bytes)
        _check_choice("envelope", self.envelope, ENVELOPES)
        if self.decay not in DECAYS:
            raise ValueError(f"decay must be 'last' or 'first', got {self.decay!r}")

    def replace(self, **settings) -> RunConfig:
        """A copy with the given settings changed, validated as a new
        `RunConfig`."""
        unknown = set(settings) - set(FIELDS)
        if unknown:
            raise TypeError(f"RunConfig has no settings {sorted(unknown)}")
        kept = {k: getattr(self, k) for k in FIELDS}
        kept.update(settings)
        return RunConfig(**kept)

    def traced_flags(self):
        """One JAX boolean per `TRACEABLE` setting: True where it is invalid
        (the checks of `__check_init__`, on values that may be traced)."""
        return traced_flags(**{name: getattr(self, name) for name, _ in TRACEABLE})

    def as_dict(self) -> dict:
        """Every setting, by name (the values as held)."""
        return {k: getattr(self, k) for k in FIELDS}


FIELDS = (
    "t0", "fs", "tol", "solver", "entry_fraction", "dtmin", "max_steps",
    "max_output_bytes", "envelope", "decay",
)  # fmt: skip

DEFAULT = RunConfig()


def traced_flags(*, t0, tol, entry_fraction, dtmin):
    """`RunConfig.traced_flags` on loose values (concrete or traced)."""
    values = dict(t0=t0, tol=tol, entry_fraction=entry_fraction, dtmin=dtmin)
    return [rule_flag(values[name], rule) for name, rule in TRACEABLE]


def resolve(config: RunConfig | None, **settings) -> RunConfig:
    """`config` (default `RunConfig()`) with the settings given as keywords
    (those not `UNSET`) in place of its own."""
    if config is None:
        config = DEFAULT
    elif not isinstance(config, RunConfig):
        raise TypeError(f"config must be a pidjax.RunConfig, got {type(config).__name__}")
    given = {k: v for k, v in settings.items() if v is not UNSET}
    return config.replace(**given) if given else config

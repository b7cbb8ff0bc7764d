"""pidjax: particle impact dampers on a linear primary structure, in JAX.

The everyday API; implementation lives in the private modules. Enable float64
before use: `jax.config.update("jax_enable_x64", True)`.
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

from ._adjoints import CheckpointAdjoint as CheckpointAdjoint
from ._adjoints import ForwardAdjoint as ForwardAdjoint
from ._analysis import decay_time as decay_time
from ._analysis import hilbert_envelope as hilbert_envelope
from ._analysis import ps_energy_envelope as ps_energy_envelope
from ._analysis import rms_bandwidth as rms_bandwidth
from ._analysis import system_envelope as system_envelope
from ._analysis import time_bandwidth_product as time_bandwidth_product
from ._analysis import wavelet_spectrum as wavelet_spectrum
from ._batch import run_lanes as run_lanes
from ._batch import stack_scenes as stack_scenes
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._config import RunConfig as RunConfig
from ._contact import hertz_contact_time as hertz_contact_time
from ._contact import hertz_max_overlap as hertz_max_overlap
from ._contact import normal_force as normal_force
from ._dynamics import HalfSineShock as HalfSineShock
from ._dynamics import Model1D as Model1D
from ._dynamics import Model2D as Model2D
from ._dynamics import State1D as State1D
from ._dynamics import State2D as State2D
from ._dynamics import make_model as make_model
from ._energy import Ledger as Ledger
from ._energy import balance_residual as balance_residual
from ._ensemble import metrics_ensemble as metrics_ensemble
from ._integrate import INVALID_INPUT as INVALID_INPUT
from ._integrate import SOLVERS as SOLVERS
from ._integrate import ContactStrainWarning as ContactStrainWarning
from ._integrate import SamplingWarning as SamplingWarning
from ._integrate import Solution as Solution
from ._integrate import SolverStats as SolverStats
from ._integrate import result_name as result_name
from ._integrate import simulate as simulate
from ._measure_grad import DIFFERENTIABLE_MEASURES as DIFFERENTIABLE_MEASURES
from ._measure_grad import MeasureGrad as MeasureGrad
from ._measure_grad import measure_fn as measure_fn
from ._measure_grad import measure_grad as measure_grad
from ._measure_grad import simulate_ad as simulate_ad
from ._members import CHAOTIC_KEYS as CHAOTIC_KEYS
from ._members import DEFAULT_SIZE as DEFAULT_SIZE
from ._members import PERTURBATIONS as PERTURBATIONS
from ._metrics import METRIC_KEYS as METRIC_KEYS
from ._metrics import metrics as metrics
from ._optimize import DesignHistory as DesignHistory
from ._optimize import optimize_container as optimize_container
from ._optimize import smoothed_gradient as smoothed_gradient
from ._optimize import smoothed_objective as smoothed_objective
from ._paper import paper_scene as paper_scene
from ._plateau import PLATEAU_KEYS as PLATEAU_KEYS
from ._plateau import format_plateau as format_plateau
from ._plateau import plateau as plateau
from ._results import RESULTS as RESULTS
from ._scene import Material as Material
from ._scene import PrimaryStructure as PrimaryStructure
from ._scene import Scene1D as Scene1D
from ._scene import Scene2D as Scene2D
from ._scene import custom_scene as custom_scene
from ._studies import gradient_growth as gradient_growth
from ._sweep import ChunkWarning as ChunkWarning
from ._sweep import sweep as sweep

try:
    __version__ = _version("pidjax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

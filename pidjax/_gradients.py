"""The differentiable solves under the module name scripts import: re-exports.

The code lives in `pidjax._adjoints` (the adjoints), `pidjax._impulse` (the
impulse-corrected model), `pidjax._tangent` (the tangent controller),
`pidjax._differentiable` (`simulate(..., adjoint=...)`, `_solve_ad`),
`pidjax._measure_grad` (measure gradients) and `pidjax._studies`.
"""

from ._adjoints import MAX_CHECKPOINTS as MAX_CHECKPOINTS
from ._adjoints import MODES as MODES
from ._adjoints import SAVE_CHECKPOINTS as SAVE_CHECKPOINTS
from ._adjoints import CheckpointAdjoint as CheckpointAdjoint
from ._adjoints import ForwardAdjoint as ForwardAdjoint
from ._adjoints import adjoint_for as adjoint_for
from ._differentiable import _solve_ad as _solve_ad
from ._differentiable import _stop as _stop
from ._impulse import FOLD_MARGIN as FOLD_MARGIN
from ._impulse import ImpulseFlatModel as ImpulseFlatModel
from ._impulse import ImpulseFlatModel2D as ImpulseFlatModel2D
from ._impulse import _fold_solve as _fold_solve
from ._impulse import _ImpulseModel as _ImpulseModel
from ._impulse import _inverse_no_pivot as _inverse_no_pivot
from ._measure_grad import DIFFERENTIABLE_MEASURES as DIFFERENTIABLE_MEASURES
from ._measure_grad import MeasureGrad as MeasureGrad
from ._measure_grad import _measure_grad as _measure_grad
from ._measure_grad import _MeasureFn as _MeasureFn
from ._measure_grad import measure_fn as measure_fn
from ._measure_grad import measure_grad as measure_grad
from ._measure_grad import simulate_ad as simulate_ad
from ._studies import gradient_growth as gradient_growth
from ._tangent import EVENT_REACH as EVENT_REACH
from ._tangent import TangentController as TangentController
from ._tangent import _event_in_step as _event_in_step

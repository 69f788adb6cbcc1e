"""optax optimisers on the groups through tangent-space gradients and right retractions:
`se3_optimizer` for (..., 4, 4) poses, `manifold_optimizer` / `tangent_grad` for pytrees of
SE(3), SO(3), Sim(3), SE(2), SO(2) elements and plain arrays."""

from . import _optim
from ._jit import public
from ._optim import KINDS as KINDS
from ._optim import ManifoldOptimizer as ManifoldOptimizer
from ._optim import SE3Optimizer as SE3Optimizer
from ._optim import manifold_optimizer as manifold_optimizer
from ._optim import retract as retract
from ._optim import se3_optimizer as se3_optimizer
from ._optim import tangent_grad as tangent_grad
from ._optim import value_and_tangent_grad as value_and_tangent_grad
from ._optim import zero_tangents as zero_tangents

tangent_gradient = public(_optim.tangent_gradient)

__all__ = [
    "KINDS",
    "ManifoldOptimizer",
    "SE3Optimizer",
    "manifold_optimizer",
    "retract",
    "se3_optimizer",
    "tangent_grad",
    "tangent_gradient",
    "value_and_tangent_grad",
    "zero_tangents",
]

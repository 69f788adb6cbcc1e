"""optax optimisers on SE(3) through tangent-space gradients and `se3.retract`."""

from ._optim import SE3Optimizer as SE3Optimizer
from ._optim import se3_optimizer as se3_optimizer
from ._optim import tangent_gradient as tangent_gradient

__all__ = ["SE3Optimizer", "se3_optimizer", "tangent_gradient"]

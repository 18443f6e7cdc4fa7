"""Adam on one parameter vector, without ``torch.optim``.

Render-and-compare (:func:`catpose.refine.render_and_compare`) runs Adam on a single
vector of a few corrections. ``torch.optim.Adam`` gives the same steps, but its first
construction in a process imports ``torch._dynamo`` (1.2-1.9 s on this project's 2-core
VM: the first object of every ``catpose estimate`` and ``catpose eval`` paid it) and
each of its steps costs about 75 us against 30 us here. The update is the one of
``torch.optim.Adam``'s single-tensor path with its defaults (``betas=(0.9, 0.999)``,
``eps=1e-8``, no weight decay, no AMSGrad), operation for operation, so the steps are
bitwise the same (``tests/refine/test_adam.py`` checks it against ``torch.optim.Adam``).
"""

from __future__ import annotations

import torch

from catpose.errors import InputError

__all__ = ["VectorAdam"]


class VectorAdam:
    """Adam (Kingma and Ba, 2015) on one tensor that carries a ``.grad``.

    Args:
        parameter: The tensor optimised in place (``requires_grad=True``).
        lr: Step size.
        betas: Decay rates of the first and second moment estimates.
        eps: Added to the second moment's square root.

    Raises:
        InputError: ``parameter`` does not require gradients, or a setting is out of
            range.
    """

    def __init__(
        self,
        parameter: torch.Tensor,
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ):
        if not parameter.requires_grad:
            raise InputError("VectorAdam's parameter must require gradients")
        if not lr > 0 or not eps >= 0 or not all(0 <= b < 1 for b in betas):
            raise InputError(f"need lr > 0, eps >= 0, 0 <= betas < 1; got {lr}, {eps}, {betas}")
        self.parameter = parameter
        self.lr, self.eps = float(lr), float(eps)
        self.beta1, self.beta2 = float(betas[0]), float(betas[1])
        self.steps = 0
        self._first = torch.zeros_like(parameter, memory_format=torch.preserve_format)
        self._second = torch.zeros_like(parameter, memory_format=torch.preserve_format)

    def zero_grad(self) -> None:
        """Drop the parameter's gradient (as ``set_to_none=True``)."""
        self.parameter.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One update from ``parameter.grad`` (none: nothing happens, as in torch)."""
        grad = self.parameter.grad
        if grad is None:
            return
        self.steps += 1
        count = float(self.steps)
        self._first.lerp_(grad, 1 - self.beta1)
        self._second.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
        step_size = self.lr / (1 - self.beta1**count)
        root_correction = (1 - self.beta2**count) ** 0.5
        denominator = (self._second.sqrt() / root_correction).add_(self.eps)
        self.parameter.addcdiv_(self._first, denominator, value=-step_size)

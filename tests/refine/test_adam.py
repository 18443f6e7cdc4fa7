"""VectorAdam takes torch.optim.Adam's steps (the oracle), bitwise, without torch.optim."""

import pytest
import torch

from catpose.errors import InputError
from catpose.refine.adam import VectorAdam


def _trajectories(dtype, lr, steps=60, size=9, seed=0):
    """The iterates of torch.optim.Adam and of VectorAdam on the same non-convex loss
    (gradients of both signs over nine orders of magnitude)."""
    g = torch.Generator().manual_seed(seed)
    scales = torch.logspace(-6, 3, size, dtype=torch.float64).to(dtype)
    target = torch.randn(size, generator=g, dtype=torch.float64).to(dtype)

    def loss(x):
        return (scales * (torch.sin(3 * x) + (x - target) ** 2)).sum()

    runs = []
    for make in (lambda p: torch.optim.Adam([p], lr=lr), lambda p: VectorAdam(p, lr=lr)):
        x = torch.zeros(size, dtype=dtype, requires_grad=True)
        optimizer = make(x)
        path = []
        for _ in range(steps):
            optimizer.zero_grad()
            loss(x).backward()
            optimizer.step()
            path.append(x.detach().clone())
        runs.append(torch.stack(path))
    return runs


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("lr", [1.0, 0.01])
def test_steps_are_torch_adams_bitwise(dtype, lr):
    reference, ours = _trajectories(dtype, lr)
    assert torch.equal(reference, ours)
    assert (reference[-1] - reference[0]).abs().min() > 0  # every coordinate moved


def test_no_gradient_is_no_step_and_zero_grad_drops_it():
    x = torch.ones(3, dtype=torch.float64, requires_grad=True)
    optimizer = VectorAdam(x, lr=0.5)
    optimizer.step()
    assert torch.equal(x.detach(), torch.ones(3, dtype=torch.float64))
    (x**2).sum().backward()
    optimizer.step()
    # the first Adam step moves each coordinate by lr against its gradient's sign
    assert torch.allclose(x.detach(), torch.full((3,), 0.5, dtype=torch.float64))
    optimizer.zero_grad()
    assert x.grad is None


@pytest.mark.parametrize(
    "kwargs",
    [{"lr": 0.0}, {"lr": -1.0}, {"eps": -1e-8}, {"betas": (0.9, 1.0)}, {"betas": (-0.1, 0.9)}],
)
def test_bad_settings_raise(kwargs):
    with pytest.raises(InputError):
        VectorAdam(torch.zeros(2, requires_grad=True), **kwargs)


def test_a_tensor_without_gradients_is_refused():
    with pytest.raises(InputError, match="require gradients"):
        VectorAdam(torch.zeros(2))

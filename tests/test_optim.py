"""mkdata.optim.Adam against torch.optim.Adam: the same parameters bit for bit, and no
torch._dynamo import."""

import subprocess
import sys

import pytest
import torch

from mkdata.optim import Adam, adam


def _loss(params):
    a, b = params
    return (a.sin() ** 2).sum() + 1e-3 * (b**3).sum() + a.mean() * b.sum()


@pytest.mark.parametrize("fused", [False, True])
def test_same_steps_as_torch(fused):
    torch.manual_seed(0)
    ours = [torch.randn(7, 5, requires_grad=True), torch.randn(3, requires_grad=True)]
    theirs = [p.detach().clone().requires_grad_(True) for p in ours]
    start = ours[0].detach().clone()
    mine = Adam(ours, 0.03, fused=fused)
    reference = torch.optim.Adam(theirs, lr=0.03, fused=fused)
    for _ in range(60):
        for params, optimiser in ((ours, mine), (theirs, reference)):
            optimiser.zero_grad()
            _loss(params).backward()
            optimiser.step()
            for group in optimiser.param_groups:  # a decaying learning rate, as refine does
                group["lr"] *= 0.99
    assert all(torch.equal(a, b) for a, b in zip(ours, theirs))
    assert (ours[0] - start).abs().max() > 0.1  # it did optimise


def test_parameter_without_gradient_is_left_alone():
    used, unused = torch.ones(3, requires_grad=True), torch.ones(2, requires_grad=True)
    optimiser = Adam([used, unused], 0.1)
    (used**2).sum().backward()
    optimiser.step()
    assert torch.equal(unused, torch.ones(2)) and not torch.equal(used, torch.ones(3))


def test_single_tensor_update_refuses_other_devices():
    with pytest.raises(ValueError, match="CPU"):
        Adam([torch.zeros(1, device="meta", requires_grad=True)], 0.1)
    assert isinstance(
        adam([torch.zeros(1, device="meta", requires_grad=True)], 0.1), torch.optim.Adam
    )


def test_does_not_import_dynamo():
    code = (
        "import sys, torch\n"
        "from mkdata.optim import Adam\n"
        "p = torch.zeros(3, requires_grad=True)\n"
        "p.grad = torch.ones(3)\n"
        "Adam([p], 0.1).step()\n"
        "Adam([p], 0.1, fused=True).step()\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

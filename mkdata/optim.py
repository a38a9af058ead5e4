"""Adam for the per-portrait optimisations, without torch's start-up cost.

Every ``torch.optim`` optimiser imports ``torch._dynamo`` at its first ``step()`` (to check whether
it is being compiled): 1.5-3 s on a laptop CPU, paid once per process, a quarter of a preview
``mkdata run``. :class:`Adam` makes the same update with the same kernels, bit for bit (tested
against ``torch.optim.Adam``): the fused kernel (``fused=True``, CPU and CUDA) or, on the CPU, the
single-tensor arithmetic of ``torch.optim.Adam``'s default there. Anything else (the foreach
update ``torch.optim.Adam`` uses by default on CUDA) is left to ``torch.optim.Adam`` itself, see
:func:`adam`.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


class Adam:
    """Adam (Kingma and Ba 2015) with torch's defaults: betas (0.9, 0.999), eps 1e-8, no weight
    decay. The learning rate lives in ``param_groups[0]["lr"]`` as in ``torch.optim``.

    Args:
        params: the tensors to optimise (``requires_grad``).
        lr: learning rate.
        fused: use torch's fused kernel (one pass per tensor group); else the single-tensor
            update, CPU tensors only.
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor],
        lr: float,
        *,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        fused: bool = False,
    ) -> None:
        self.params = list(params)
        if not self.params:
            raise ValueError("Adam got no parameters")
        if not fused and any(p.device.type != "cpu" for p in self.params):
            raise ValueError("the single-tensor Adam runs on CPU tensors (use fused=True)")
        self.param_groups = [{"lr": float(lr)}]
        self.betas, self.eps, self.fused = betas, eps, fused
        scalar = dict(dtype=torch.float32)
        # torch keeps the step count on the parameter's device for the fused kernel, on the CPU
        # otherwise
        self._steps = [
            torch.zeros((), device=p.device, **scalar) if fused else torch.tensor(0.0, **scalar)
            for p in self.params
        ]
        self._exp_avg = [
            torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params
        ]
        self._exp_avg_sq = [
            torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params
        ]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        lr = self.param_groups[0]["lr"]
        beta1, beta2 = self.betas
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        if self.fused:
            groups: dict = {}
            for i in live:
                groups.setdefault((self.params[i].device, self.params[i].dtype), []).append(i)
            for index in groups.values():
                steps = [self._steps[i] for i in index]
                torch._foreach_add_(steps, 1)
                torch._fused_adam_(
                    [self.params[i] for i in index],
                    [self.params[i].grad for i in index],
                    [self._exp_avg[i] for i in index],
                    [self._exp_avg_sq[i] for i in index],
                    [],
                    steps,
                    amsgrad=False,
                    lr=lr,
                    beta1=beta1,
                    beta2=beta2,
                    weight_decay=0.0,
                    eps=self.eps,
                    maximize=False,
                    grad_scale=None,
                    found_inf=None,
                )
            return
        for i in live:  # torch.optim.Adam's single-tensor update, operation for operation
            param, grad = self.params[i], self.params[i].grad
            exp_avg, exp_avg_sq = self._exp_avg[i], self._exp_avg_sq[i]
            self._steps[i] += 1
            step = self._steps[i].item()
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            step_size = lr / (1 - beta1**step)
            denom = (exp_avg_sq.sqrt() / (1 - beta2**step) ** 0.5).add_(self.eps)
            param.addcdiv_(exp_avg, denom, value=-step_size)


def adam(params: Iterable[torch.Tensor], lr: float, *, fused: bool = False):
    """An Adam optimiser of ``params``: :class:`Adam` where it reproduces ``torch.optim.Adam``
    (fused, or single-tensor on the CPU), else ``torch.optim.Adam`` itself (its foreach update on
    CUDA); the same steps either way."""
    params = list(params)
    if fused or all(p.device.type == "cpu" for p in params):
        return Adam(params, lr, fused=fused)
    return torch.optim.Adam(params, lr=lr)

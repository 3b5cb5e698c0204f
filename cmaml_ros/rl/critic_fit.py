"""The critics' regression fit, written out: forward, backward and Adam without autograd.

A TRPO epoch fits both critics by `epochs` passes of minibatch MSE regression (OmniSafe's
critic update). Each minibatch step is ~20 small tensor operations, so autograd's graph
building and `torch.optim`'s per-step Python cost more than the arithmetic: on 20,000
samples, 10 epochs of 128 (1,570 steps) took 1.33 s of a 3.2 s env1 epoch.

This module does the same steps by hand:
- each epoch gathers the permuted samples once and slices contiguous minibatches (the same
  rows, in the same order, as indexing a permutation per minibatch);
- the backward pass of the stacked MLP (`nets.CriticPair`: baddbmm, tanh) is the chain rule
  written with the very kernels autograd calls (`bmm`, `sum`, `aten.tanh_backward`) in
  autograd's order, so the gradients are bitwise equal;
- Adam is the one kernel `torch.optim.Adam(fused=True)` runs (`torch._fused_adam_`), called on
  that optimiser's own state tensors, so its state dict (and every checkpoint) is unchanged.

The result equals the autograd loop bit for bit (`tests/test_rl_math.py` keeps that loop as the
reference and compares parameters, optimiser state and losses). An optimiser this fast path
does not cover (not fused Adam, or amsgrad, maximize, ...) takes `opt.step()`.
"""

from __future__ import annotations

import torch

from cmaml_ros.rl.nets import CriticPair

_tanh_backward = torch.ops.aten.tanh_backward


def _fast_adam_groups(opt: torch.optim.Optimizer):
    """Per param group: (params, exp_avgs, exp_avg_sqs, steps, hyperparameters), with the
    state initialised as Adam initialises it; None when `opt` is not a plain fused Adam."""
    if not isinstance(opt, torch.optim.Adam):
        return None
    groups = []
    for g in opt.param_groups:
        plain = (
            g.get("fused")
            and not g["amsgrad"]
            and not g["maximize"]
            and not g["capturable"]
            and not g["differentiable"]
            and not g.get("decoupled_weight_decay", False)
            and not isinstance(g["lr"], torch.Tensor)
        )
        if not plain:
            return None
        params = [p for p in g["params"] if p.requires_grad]
        for p in params:
            st = opt.state[p]
            if len(st) == 0:  # as Adam._init_group with fused=True
                st["step"] = torch.tensor(0.0, dtype=torch.float32)
                st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        groups.append(
            (
                params,
                [opt.state[p]["exp_avg"] for p in params],
                [opt.state[p]["exp_avg_sq"] for p in params],
                [opt.state[p]["step"] for p in params],
                g,
            )
        )
    return groups


def fit_critics(
    critics: CriticPair,
    opt: torch.optim.Optimizer,
    obs: torch.Tensor,
    targets: torch.Tensor,
    epochs: int,
    batch_size: int,
    max_grad_norm: float,
    gen: torch.Generator,
) -> torch.Tensor:
    """`epochs` passes of minibatch MSE regression of both critics (obs: (N, obs_dim),
    targets: (2, N)); each critic's gradient norm clipped to `max_grad_norm`. Returns the last
    minibatch's loss per critic, shape (2,) (zeros when nothing was fitted)."""
    n = obs.shape[0]
    weights, biases = list(critics.weights), list(critics.biases)
    layers = len(weights)
    groups = _fast_adam_groups(opt)
    last = torch.zeros(2)
    with torch.no_grad():
        for _ in range(epochs):
            perm = torch.randperm(n, generator=gen)
            obs_p, tgt_p = obs[perm], targets[:, perm]
            for i in range(0, n, batch_size):
                x = obs_p[i : i + batch_size].unsqueeze(0).expand(2, -1, -1)
                tgt = tgt_p[:, i : i + batch_size]
                acts = [x]  # each layer's input; tanh outputs are the next layers' inputs
                h = x
                for k in range(layers):
                    h = torch.baddbmm(biases[k], h, weights[k])
                    if k < layers - 1:
                        h = torch.tanh(h)
                        acts.append(h)
                diff = h.squeeze(-1) - tgt
                last = diff.square().mean(1)
                m = diff.shape[1]
                # d(sum of per-critic means)/d pred, as autograd forms it: mean's backward
                # (ones / m), then pow's (times 2 * diff).
                g = ((torch.ones(2, 1).expand(2, m) / m) * (2 * diff)).unsqueeze(-1)
                for k in reversed(range(layers)):
                    weights[k].grad = torch.bmm(acts[k].transpose(1, 2), g)
                    biases[k].grad = g.sum(1, keepdim=True)
                    if k > 0:
                        g = _tanh_backward(torch.bmm(g, weights[k].transpose(1, 2)), acts[k])
                critics.clip_grad_norm_(max_grad_norm)
                if groups is None:
                    opt.step()
                    continue
                for params, exp_avgs, exp_avg_sqs, steps, hp in groups:
                    torch._foreach_add_(steps, 1)
                    torch._fused_adam_(
                        params,
                        [p.grad for p in params],
                        exp_avgs,
                        exp_avg_sqs,
                        [],
                        steps,
                        amsgrad=False,
                        lr=hp["lr"],
                        beta1=hp["betas"][0],
                        beta2=hp["betas"][1],
                        weight_decay=hp["weight_decay"],
                        eps=hp["eps"],
                        maximize=False,
                        grad_scale=None,
                        found_inf=None,
                    )
    for p in critics.parameters():
        p.grad = None
    return last

"""Actor and critic networks: ReLU multilayer perceptrons as plain tensors, with their own backward.

Why not nn.Sequential and autograd: on one CPU core the reference-size DDPG update (3x256,
batch 256) took 8.2 ms with autograd, and its bf16 autocast version 6.0 ms, of which the
matmuls were 2.5 ms: the rest was graph building, a bf16 cast of every weight at every use,
and per-tensor optimiser bookkeeping. Here every parameter of a network lives in one flat fp32
tensor, so a network is one Adam tensor, one cast to the compute dtype per step and one lerp
for its target; the backward pass is the chain rule, two matmuls a layer. tests/test_networks.py
checks the gradients against autograd's.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

COMPUTE_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def _relu_backward(grad: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
    """ReLU's backward: the gradient where the ReLU's output is > 0 (or NaN), 0 elsewhere.

    In bf16 this is done on the bits, because aten's threshold_backward has no vectorised bf16
    path on CPU (in the update it cost about 60 us a call, against 15 us in fp32). A ReLU
    output is +0 (-0 from a -0 input), a positive number or NaN of either sign. Its int16 view
    without the sign bit, clamped to at most 1, is 0 for +-0 and 1 otherwise; multiplying the
    gradient's bits by it keeps or zeroes them (in place: grad is a fresh product). For every
    value a ReLU can output this gives threshold_backward's bits, which tests/test_networks.py
    checks.
    """
    if output.dtype != torch.bfloat16:
        return torch.ops.aten.threshold_backward(grad, output, 0)
    keep = output.view(torch.int16).bitwise_and(0x7FFF).clamp_max_(1)
    return grad.view(torch.int16).mul_(keep).view(torch.bfloat16)


def _linear(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """h @ w.T + b for one network, or for stacked ones (a leading seeds dimension).

    A stacked layer is one batched matmul, which gives each seed an unbatched F.linear's bits,
    except for a single output (the critic's Q), which torch runs as a matrix-vector product,
    rounded differently: that layer goes seed by seed.
    """
    if w.dim() == 2:
        return F.linear(h, w, b)
    if w.shape[1] == 1:
        return torch.stack([F.linear(hs, ws, bs) for hs, ws, bs in zip(h, w, b)])
    return torch.baddbmm(b.unsqueeze(-2), h, w.mT)


def _weight_grad(g: torch.Tensor, h: torch.Tensor, out: torch.Tensor) -> None:
    """out <- g.T @ h, the weight gradient, for one network or stacked ones (see _linear)."""
    if g.dim() == 2:
        torch.mm(g.t(), h, out=out)
    elif g.shape[-1] == 1:
        for gs, hs, outs in zip(g, h, out):
            torch.mm(gs.t(), hs, out=outs)
    else:
        torch.bmm(g.mT, h, out=out)


class MLP:
    """Linear layers with ReLU between them and an optional tanh on the output.

    With `seeds=N` it is N networks of the same sizes stacked, one per seed (SeedBatch in
    ddpg.py): each layer's weights are one (N, out, in) block of the flat tensor, its biases one
    (N, out) block after it, and each layer of forward() and backward() is one batched matmul
    over the seeds. `row` and `set_row` read and write one seed's network in an unbatched
    MLP's layout. A stack starts at zero, drawing nothing from torch's generator.

    `params` (fp32) is the master copy the optimiser steps, `grad` its gradient. With bf16, the
    layers run in bf16 on a bf16 copy of their weights, which `sync()` refreshes after the
    master copy changed, and the network's output comes back in fp32. One layer stays fp32: the
    last one of a network without a tanh (the critic), so that Q values come out at full
    precision: they reach 1/(1-gamma) = 50 in magnitude, where bf16's step is 0.25, coarser
    than one step's reward. A tanh output lies in [-1, 1], where bf16's step is at most 2^-8,
    far below the exploration noise. The first layer's inputs (the normalised observation and
    goal, clipped to +-5) are rounded to bf16's 8-bit mantissa, as under torch's autocast.
    """

    def __init__(self, sizes: list[int], tanh_out: bool, device: torch.device,
                 precision: str = "fp32", seeds: int | None = None):
        self.sizes, self.tanh_out = list(sizes), tanh_out
        shapes = list(zip(sizes[1:], sizes[:-1]))  # (out, in), as nn.Linear's weight
        total = sum(o * i + o for o, i in shapes)
        self.seeds = seeds
        total *= seeds or 1
        self.params = torch.empty(total, device=device)
        self.grad = torch.zeros(total, device=device)
        self.params.grad = self.grad  # what torch.optim steps
        low = COMPUTE_DTYPES[precision]
        last = len(shapes) - 1
        low_layers = len(shapes) if tanh_out else last  # the critic's last layer stays fp32
        self.layer_dtypes = [low if layer < low_layers else torch.float32
                             for layer in range(len(shapes))]
        self.weights, self.biases = self._views(self.params)
        self._w, self._b = list(self.weights), list(self.biases)
        self._gw, self._gb = self._views(self.grad)
        # the bf16 layers come first in the flat tensor: one slice to cast
        offsets = [0]
        for o, i in shapes:
            offsets.append(offsets[-1] + (o * i + o) * (seeds or 1))
        self._low = slice(0, offsets[low_layers]) if low != torch.float32 else slice(0, 0)
        if self._low.stop > self._low.start:
            self._compute = torch.empty(total, device=device, dtype=low)
            self._compute_grad = torch.empty_like(self._compute)
            w, b = self._views(self._compute)
            gw, gb = self._views(self._compute_grad)
            for layer in range(low_layers):
                self._w[layer], self._b[layer] = w[layer], b[layer]
                self._gw[layer], self._gb[layer] = gw[layer], gb[layer]
        if seeds is not None:  # a stack: its seeds' own networks are copied in (SeedBatch)
            self.params.zero_()
            return
        for (_, fan_in), w, b in zip(shapes, self.weights, self.biases):
            bound = 1.0 / math.sqrt(fan_in)  # nn.Linear's default initialisation
            w.uniform_(-bound, bound)
            b.uniform_(-bound, bound)
        self.sync()

    def _views(self, flat: torch.Tensor):
        """Each layer's weight (out, in) and bias (out,) in flat, (seeds, ...) when stacked."""
        weights, biases, offset = [], [], 0
        lead = () if self.seeds is None else (self.seeds,)
        n = self.seeds or 1
        for o, i in zip(self.sizes[1:], self.sizes[:-1]):
            weights.append(flat[offset:offset + n * o * i].view(*lead, o, i))
            offset += n * o * i
            biases.append(flat[offset:offset + n * o].view(*lead, o))
            offset += n * o
        return weights, biases

    def pieces(self, flat: torch.Tensor, seed: int) -> list[torch.Tensor]:
        """Seed `seed`'s weights and biases in a stacked tensor laid out as params (the
        parameters, their gradient, an Adam moment), in an unbatched network's flat order."""
        weights, biases = self._views(flat)
        return [t[seed] for pair in zip(weights, biases) for t in pair]

    def row(self, flat: torch.Tensor, seed: int) -> torch.Tensor:
        """Seed `seed`'s part of a stacked tensor as one unbatched network's flat tensor."""
        return torch.cat([t.flatten() for t in self.pieces(flat, seed)])

    def set_row(self, flat: torch.Tensor, seed: int, values: torch.Tensor) -> None:
        """Write one unbatched network's flat tensor into seed `seed`'s part of flat."""
        offset = 0
        for t in self.pieces(flat, seed):
            t.copy_(values[offset:offset + t.numel()].view_as(t))
            offset += t.numel()

    def sync(self) -> None:
        """Refresh the low-precision copy after `params` changed (an optimiser step, a load)."""
        if self._low.stop > self._low.start:
            self._compute[self._low].copy_(self.params[self._low])

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Output for x in fp32 from the master weights, keeping nothing (acting)."""
        h = x
        for layer, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = F.linear(h, w, b)
            if layer < len(self.weights) - 1:
                h = h.relu_()
        return h.tanh_() if self.tanh_out else h

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Output (fp32), and each layer's input in that layer's dtype, which backward() needs."""
        inputs: list[torch.Tensor] = []
        h = x
        last = len(self._w) - 1
        for layer, (w, b, dtype) in enumerate(zip(self._w, self._b, self.layer_dtypes)):
            h = h.to(dtype)
            inputs.append(h)
            h = _linear(h, w, b)
            if layer < last:
                h = h.relu_()
        h = h.float()
        if self.tanh_out:
            h = h.tanh_()
        inputs.append(h)  # the output: tanh's backward is written in it
        return h, inputs

    def backward(self, grad_out: torch.Tensor, inputs: list[torch.Tensor],
                 weights: bool = True, input_columns: slice | None = None) -> torch.Tensor | None:
        """Backpropagate d loss / d output through the layers of the forward() that gave `inputs`.

        With `weights`, `grad` receives d loss / d params (overwritten, not accumulated). With
        `input_columns`, returns d loss / d input for those columns of the input only: the actor's
        loss needs the critic's gradient with respect to the action, not to the observation.
        """
        g = grad_out.to(inputs[-1].dtype)
        if self.tanh_out:
            g = torch.ops.aten.tanh_backward(g, inputs[-1])
        result = None
        for layer in range(len(self._w) - 1, -1, -1):
            h = inputs[layer]
            g = g.to(h.dtype)
            if weights:
                _weight_grad(g, h, self._gw[layer])
                torch.sum(g, -2, out=self._gb[layer])
            if layer > 0:
                g = _relu_backward(g @ self._w[layer], h)
            elif input_columns is not None:
                result = (g @ self._w[0][..., input_columns]).float()
        if weights and self._low.stop > self._low.start:
            self.grad[self._low].copy_(self._compute_grad[self._low])
        return result

    def soft_update(self, source: MLP, polyak: float) -> None:
        """params <- polyak * params + (1 - polyak) * source.params (a target network)."""
        self.params.lerp_(source.params, 1.0 - polyak)
        self.sync()

    def state_dict(self) -> dict:
        return {"sizes": self.sizes, "params": self.params.detach().clone()}

    def load_state_dict(self, state: dict) -> None:
        if list(state["sizes"]) != self.sizes:
            raise ValueError(f"network sizes {state['sizes']} do not match {self.sizes}")
        self.params.copy_(state["params"])
        self.sync()

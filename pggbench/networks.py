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


def _relu_(h: torch.Tensor) -> torch.Tensor:
    """ReLU in place: h where h > 0, +0 where h <= 0 (-0 included), NaN kept as NaN.

    In bf16 on the CPU this is one pass on the int16 view, 3.5x faster than torch's relu_
    (46 against 13 us a (5, 256, 256) pass here), which converts every element to fp32 and
    back. As int16 a bf16 value is >= 0 where its sign bit is clear (+0, positive numbers,
    +inf, +NaN); with the sign bit set, -inf is -128 (0xFF80), a NaN lies above it (0xFF81
    to 0xFFFF) and -0 and every other negative number below. threshold_(v, -128, 0) (v where
    v > -128, else 0) therefore zeroes the negatives and -0 and keeps every NaN as it is, so
    a NaN still reaches the losses (a cell stops on a non-finite one). For every other value
    it gives torch's relu's bits but one: -0 comes out as +0, not -0, which no finite value
    downstream can tell apart (tests/test_networks.py checks all 65,536 bit patterns).
    """
    if h.dtype != torch.bfloat16 or h.device.type != "cpu":  # a GPU has fast bf16 ReLUs
        return h.relu_()
    torch.threshold_(h.view(torch.int16), -128, 0)
    return h


def _relu_backward(grad: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
    """ReLU's backward: the gradient where the ReLU's output is > 0, 0 where it is 0 (a NaN
    output: below).

    In bf16 on the CPU this is aten's threshold_backward on the int16 views, written into
    grad (a fresh product): aten has no vectorised bf16 path for it on the CPU (53 us a (5,
    256, 256) pass here, against 16 on the int16 view). _relu_'s output is +0, a positive
    number or +inf, which are <= 0 as int16 only where they are +0, or a NaN. The one
    difference from threshold_backward in bf16: a NaN with its sign bit set (negative as
    int16; torch's casts write NaN so) has its gradient zeroed, not kept. A NaN activation
    reaches the update's critic or actor loss in the forward pass (_relu_ keeps it), and the
    cell stops on either (train.Cell.record_update), so no NaN gradient is needed to see a
    divergence (tests/test_networks.py checks the mask, tests/test_train.py the stop).
    """
    if output.dtype != torch.bfloat16 or output.device.type != "cpu":
        return torch.ops.aten.threshold_backward(grad, output, 0)
    bits = grad.view(torch.int16)
    torch.ops.aten.threshold_backward.grad_input(bits, output.view(torch.int16), 0, grad_input=bits)
    return grad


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


def _input_grad(g: torch.Tensor, w: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """g @ w, the gradient with respect to a layer's input, in `dtype`.

    For a layer of one output cast to another dtype (in bf16, the critic's fp32 Q layer into
    the bf16 layers before it) the product is an outer product: torch runs it as a matmul with
    an fp32 result, then casts. A broadcast multiply written straight into `dtype` is one pass
    with the same values (each element is one rounded multiply, then one rounding to dtype);
    only a zero's sign may differ (a matmul's 0 + (-0) is +0).
    """
    if w.shape[-2] == 1 and dtype != w.dtype:
        out = torch.empty((*g.shape[:-1], w.shape[-1]), dtype=dtype, device=g.device)
        return torch.mul(g, w, out=out)
    return (g @ w).to(dtype)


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

    def __init__(
        self,
        sizes: list[int],
        tanh_out: bool,
        device: torch.device,
        precision: str = "fp32",
        seeds: int | None = None,
    ):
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
        self.layer_dtypes = [
            low if layer < low_layers else torch.float32 for layer in range(len(shapes))
        ]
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
            weights.append(flat[offset : offset + n * o * i].view(*lead, o, i))
            offset += n * o * i
            biases.append(flat[offset : offset + n * o].view(*lead, o))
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
            t.copy_(values[offset : offset + t.numel()].view_as(t))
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
        """Output (fp32), and each layer's input, which backward() needs: the first layer's in
        its dtype, the others as the ReLU before them gave them (in bf16, the critic's last
        layer's too: cast to fp32 where used, so that backward masks with the bf16 bits)."""
        inputs: list[torch.Tensor] = []
        h = x.to(self.layer_dtypes[0])
        last = len(self._w) - 1
        for layer, (w, b, dtype) in enumerate(zip(self._w, self._b, self.layer_dtypes)):
            inputs.append(h)
            h = _linear(h.to(dtype), w, b)
            if layer < last:
                h = _relu_(h)
        h = h.float()
        if self.tanh_out:
            h = h.tanh_()
        inputs.append(h)  # the output: tanh's backward is written in it
        return h, inputs

    def backward(
        self,
        grad_out: torch.Tensor,
        inputs: list[torch.Tensor],
        weights: bool = True,
        input_columns: slice | None = None,
    ) -> torch.Tensor | None:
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
            h, dtype = inputs[layer], self.layer_dtypes[layer]
            g = g.to(dtype)
            if weights:
                _weight_grad(g, h.to(dtype), self._gw[layer])
                torch.sum(g, -2, out=self._gb[layer])
            if layer > 0:  # in the ReLU output's dtype, then masked by it
                g = _relu_backward(_input_grad(g, self._w[layer], h.dtype), h)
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

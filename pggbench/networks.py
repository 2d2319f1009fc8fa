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


class MLP:
    """Linear layers with ReLU between them and an optional tanh on the output.

    `params` (fp32) is the master copy the optimiser steps, `grad` its gradient. The forward and
    backward passes run in the compute dtype; in bf16 they read a bf16 copy of `params`, which
    `sync()` refreshes after the master copy changed.
    """

    def __init__(self, sizes: list[int], tanh_out: bool, device: torch.device,
                 precision: str = "fp32"):
        self.sizes, self.tanh_out, self.dtype = list(sizes), tanh_out, COMPUTE_DTYPES[precision]
        shapes = list(zip(sizes[1:], sizes[:-1]))  # (out, in), as nn.Linear's weight
        total = sum(o * i + o for o, i in shapes)
        self.params = torch.empty(total, device=device)
        self.grad = torch.zeros(total, device=device)
        self.params.grad = self.grad  # what torch.optim steps
        low_precision = self.dtype != torch.float32
        self._compute = torch.empty(total, device=device, dtype=self.dtype) if low_precision \
            else self.params
        self._compute_grad = torch.empty_like(self._compute) if low_precision else self.grad
        self.weights, self.biases = self._views(self.params, shapes)
        self._w, self._b = self._views(self._compute, shapes)
        self._gw, self._gb = self._views(self._compute_grad, shapes)
        for (_, fan_in), w, b in zip(shapes, self.weights, self.biases):
            bound = 1.0 / math.sqrt(fan_in)  # nn.Linear's default initialisation
            w.uniform_(-bound, bound)
            b.uniform_(-bound, bound)
        self.sync()

    @staticmethod
    def _views(flat: torch.Tensor, shapes: list[tuple[int, int]]):
        weights, biases, offset = [], [], 0
        for o, i in shapes:
            weights.append(flat[offset:offset + o * i].view(o, i))
            offset += o * i
            biases.append(flat[offset:offset + o])
            offset += o
        return weights, biases

    def sync(self) -> None:
        """Refresh the compute copy after `params` changed (an optimiser step, a load)."""
        if self._compute is not self.params:
            self._compute.copy_(self.params)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Output for x in fp32 from the master weights, keeping nothing (acting)."""
        return self._run(x, self.weights, self.biases, None)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Output in the compute dtype, and each layer's input, which backward() needs."""
        inputs: list[torch.Tensor] = []
        return self._run(x.to(self.dtype), self._w, self._b, inputs), inputs

    def _run(self, h, weights, biases, inputs):
        last = len(weights) - 1
        for layer, (w, b) in enumerate(zip(weights, biases)):
            if inputs is not None:
                inputs.append(h)
            h = F.linear(h, w, b)
            if layer < last:
                h = h.relu_()
        if self.tanh_out:
            h = h.tanh_()
        if inputs is not None:
            inputs.append(h)  # the output: tanh's backward is written in it
        return h

    def backward(self, grad_out: torch.Tensor, inputs: list[torch.Tensor],
                 weights: bool = True, input_columns: slice | None = None) -> torch.Tensor | None:
        """Backpropagate d loss / d output through the layers of the forward() that gave `inputs`.

        With `weights`, `grad` receives d loss / d params (overwritten, not accumulated). With
        `input_columns`, returns d loss / d input for those columns of the input only: the actor's
        loss needs the critic's gradient with respect to the action, not to the observation.
        """
        g = grad_out.to(self.dtype)
        if self.tanh_out:
            g = torch.ops.aten.tanh_backward(g, inputs[-1])
        result = None
        for layer in range(len(self._w) - 1, -1, -1):
            h = inputs[layer]
            if weights:
                torch.mm(g.t(), h, out=self._gw[layer])
                torch.sum(g, 0, out=self._gb[layer])
            if layer > 0:
                # ReLU's backward: pass the gradient where the layer's input (a ReLU output) > 0
                g = torch.ops.aten.threshold_backward(g @ self._w[layer], h, 0)
            elif input_columns is not None:
                result = g @ self._w[0][:, input_columns]
        if weights and self._compute_grad is not self.grad:
            self.grad.copy_(self._compute_grad)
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

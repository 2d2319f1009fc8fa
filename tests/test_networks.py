"""The hand-written backward pass against torch autograd on the same weights."""

import pytest
import torch
from torch import nn

from pggbench.networks import MLP, _relu_, _relu_backward

SIZES = [9, 16, 16, 3]


def autograd_twin(net: MLP) -> nn.Sequential:
    """nn.Sequential with net's weights: the reference the backward pass is checked against."""
    layers: list[nn.Module] = []
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        linear = nn.Linear(w.shape[1], w.shape[0]).double()
        with torch.no_grad():
            linear.weight.copy_(w)
            linear.bias.copy_(b)
        layers += [linear] + ([nn.ReLU()] if i < len(net.weights) - 1 else [])
    if net.tanh_out:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


@pytest.mark.parametrize("tanh_out", [False, True])
def test_gradients_equal_autograd(tanh_out):
    torch.manual_seed(0)
    net = MLP(SIZES, tanh_out, torch.device("cpu"))
    twin = autograd_twin(net)
    x = torch.randn(32, SIZES[0])
    upstream = torch.randn(32, SIZES[-1])

    y, inputs = net.forward(x)
    grad_x = net.backward(upstream, inputs, input_columns=slice(5, 9))

    x64 = x.double().requires_grad_(True)
    y64 = twin(x64)
    (y64 * upstream.double()).sum().backward()
    torch.testing.assert_close(y.double(), y64.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grad_x.double(), x64.grad[:, 5:9], rtol=1e-4, atol=1e-6)
    linears = [m for m in twin if isinstance(m, nn.Linear)]
    for layer, linear in enumerate(linears):
        weight_grad = net.grad[
            sum(o * i + o for o, i in zip(SIZES[1 : layer + 1], SIZES[:layer])) :
        ][: linear.weight.numel()].view_as(linear.weight)
        torch.testing.assert_close(weight_grad.double(), linear.weight.grad, rtol=1e-4, atol=1e-6)
    # every parameter's gradient, flattened in the same (weight, bias) order as params
    flat = torch.cat([t.grad.flatten() for m in linears for t in (m.weight, m.bias)])
    torch.testing.assert_close(net.grad.double(), flat, rtol=1e-4, atol=1e-6)


def test_backward_without_weights_leaves_grad_alone():
    torch.manual_seed(0)
    net = MLP(SIZES, False, torch.device("cpu"))
    net.grad.fill_(7.0)
    y, inputs = net.forward(torch.randn(4, SIZES[0]))
    net.backward(torch.ones_like(y), inputs, weights=False, input_columns=slice(0, 2))
    assert torch.all(net.grad == 7.0)


def test_bf16_gradients_are_as_accurate_as_autocast():
    """bf16 rounds every matmul's inputs (an 8-bit mantissa), so the gradients drift from fp32;
    the drift should be no worse than that of torch's own bf16 autocast on the same network."""
    torch.manual_seed(0)
    net32 = MLP([65, 256, 256, 20], True, torch.device("cpu"))
    net16 = MLP([65, 256, 256, 20], True, torch.device("cpu"), precision="bf16")
    net16.load_state_dict(net32.state_dict())
    x, upstream = torch.randn(256, 65), torch.randn(256, 20)
    for net in (net32, net16):
        y, inputs = net.forward(x)
        net.backward(upstream, inputs)
    assert net16.grad.dtype == torch.float32

    twin = autograd_twin(net32).float()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        (twin(x).float() * upstream).sum().backward()
    autocast = torch.cat([p.grad.flatten() for p in twin.parameters()])

    def drift(grad):
        return float((grad - net32.grad).norm() / net32.grad.norm())

    assert 0 < drift(net16.grad) < 1.5 * drift(autocast)


def test_bf16_keeps_only_the_critics_last_layer_in_fp32():
    torch.manual_seed(0)
    bf16, fp32 = torch.bfloat16, torch.float32
    critic = MLP([85, 256, 256, 256, 1], False, torch.device("cpu"), precision="bf16")
    assert critic.layer_dtypes == [bf16, bf16, bf16, fp32]
    y, inputs = critic.forward(torch.randn(8, 85))
    assert y.dtype == fp32  # Q values at full precision
    # the layers' inputs as the ReLUs gave them, the fp32 layer's too (it casts its own)
    assert [h.dtype for h in inputs[:-1]] == [bf16] * 4
    # the bf16 part is exactly the first three layers' weights and biases, at the front
    assert (critic._low.start, critic._low.stop) == (0, 85 * 256 + 256 + 2 * (256 * 256 + 256))
    actor = MLP([65, 256, 256, 20], True, torch.device("cpu"), precision="bf16")
    assert actor.layer_dtypes == [bf16, bf16, bf16]
    assert (actor._low.start, actor._low.stop) == (0, actor.params.numel())
    pi, inputs = actor.forward(torch.randn(8, 65))
    assert pi.dtype == fp32 and inputs[-1].dtype == fp32  # the tanh runs on an fp32 output
    assert torch.all(pi.abs() <= 1)
    d_input = critic.backward(
        torch.ones_like(y),
        critic.forward(torch.randn(8, 85))[1],
        weights=False,
        input_columns=slice(65, 85),
    )
    assert d_input.dtype == fp32 and d_input.shape == (8, 20)


def test_call_uses_fp32_master_weights():
    torch.manual_seed(0)
    net = MLP(SIZES, True, torch.device("cpu"), precision="bf16")
    x = torch.randn(5, SIZES[0])
    expected = autograd_twin(net)(x.double()).float()
    torch.testing.assert_close(net(x), expected, rtol=1e-5, atol=1e-6)


def test_soft_update_and_state_dict():
    torch.manual_seed(0)
    net, target = MLP(SIZES, False, torch.device("cpu")), MLP(SIZES, False, torch.device("cpu"))
    before = target.params.clone()
    target.soft_update(net, polyak=0.95)
    torch.testing.assert_close(target.params, 0.95 * before + 0.05 * net.params)
    copy = MLP(SIZES, False, torch.device("cpu"), precision="bf16")
    copy.load_state_dict(net.state_dict())
    assert torch.equal(copy.params, net.params)
    hidden = copy._low  # the bf16 copy of the hidden layer follows the load
    assert torch.equal(copy._compute[hidden], net.params[hidden].to(torch.bfloat16))
    with pytest.raises(ValueError, match="sizes"):
        MLP([9, 8, 3], False, torch.device("cpu")).load_state_dict(net.state_dict())


def test_bf16_relu_on_the_bits_over_every_bit_pattern():
    """_relu_ against max(x, 0) computed in fp64, over all 65,536 bf16 bit patterns: +0 for
    every x <= 0 (-0 and -inf included), x where x > 0, and a NaN of either sign kept bit for
    bit; equal to torch's relu everywhere but at -0 (torch keeps -0)."""
    bits = torch.arange(-32768, 32768, dtype=torch.int32).to(torch.int16)
    x = bits.view(torch.bfloat16)
    got = _relu_(x.clone())
    assert got.dtype == torch.bfloat16
    values = x.double()
    nan = values.isnan()
    expected = torch.where(values > 0, values, 0.0).to(torch.bfloat16).view(torch.int16)
    expected = torch.where(nan, bits, expected)
    assert torch.equal(got.view(torch.int16), expected)
    assert nan.sum() == 254 and got[nan].isnan().all()
    torch_relu = x.relu().view(torch.int16)
    same = got.view(torch.int16) == torch_relu
    assert (~same & ~nan).sum() == 1 and x[~same & ~nan].item() == 0.0
    assert torch.signbit(x[~same & ~nan].float()).item()  # the one difference: -0


def test_bf16_relu_backward_on_the_bits_equals_the_mask():
    """The int16 trick against a mask computed in fp64 on the same values: the gradient kept
    where _relu_'s output is > 0 or a NaN with a clear sign bit, 0 where it is +0 or a NaN
    with the sign bit set; and aten's threshold_backward's bits wherever the output is not a
    NaN."""
    torch.manual_seed(0)
    output = _relu_(torch.randn(64, 48).to(torch.bfloat16))
    # +0, a NaN with a clear sign bit, one with it set (torch writes a cast NaN so), the
    # smallest subnormal, +inf: as bits, since a cast would not keep a NaN's sign
    output.view(torch.int16)[0, :5] = torch.tensor([0, 0x7FC0, -1, 1, 0x7F80])
    grad = torch.randn(64, 48).to(torch.bfloat16)
    grad[1, :2] = torch.tensor([-0.0, float("inf")])
    values = output.double()
    keep = (values > 0) | (values.isnan() & ~torch.signbit(output.float()))
    assert keep[0].tolist()[:5] == [False, True, False, True, True]
    expected = torch.where(keep, grad.double(), 0.0).to(torch.bfloat16)
    got = _relu_backward(grad.clone(), output)
    assert got.dtype == torch.bfloat16
    assert torch.equal(got.view(torch.int16), expected.view(torch.int16))
    aten = torch.ops.aten.threshold_backward(grad, output, 0)
    finite = ~values.isnan()
    assert torch.equal(got.view(torch.int16)[finite], aten.view(torch.int16)[finite])

"""The networks against Section III-A of the paper: layer counts, channels, pooling, parameter
counts, fusions, arbitrary input sizes, gradients into both branches."""

import pytest
import torch

from learning import build_model
from learning.networks import FUSIONS, STRUCTURE_DEPTHS

# The paper's channel lists, written out here independently of the code.
APPEARANCE = [64] * 6 + [128] * 6
STRUCTURE = [32, 32, 64, 64, 64, 64, 128, 128, 128]


def conv_params(channels, in_ch, kernel_volume):
    total = 0
    for out in channels:
        total += in_ch * out * kernel_volume + out
        in_ch = out
    return total


def count(module):
    return sum(p.numel() for p in module.parameters())


def test_parameter_counts_match_the_paper():
    m = build_model("composite", "concat")
    assert count(m.appearance) == conv_params(APPEARANCE, 3, 9) == 998_208
    assert count(m.structure) == conv_params(STRUCTURE, 1, 27)
    assert [c.out_channels for c in m.appearance.convs] == APPEARANCE
    assert [c.out_channels for c in m.structure.convs] == STRUCTURE
    assert all(c.kernel_size == (3, 3) and c.stride == (1, 1) for c in m.appearance.convs)
    assert all(c.kernel_size == (3, 3, 3) for c in m.structure.convs)
    assert count(m) == count(m.appearance) + count(m.structure)  # concat has no parameters


@pytest.mark.parametrize("depth", STRUCTURE_DEPTHS)
def test_structure_depths(depth):
    s = build_model("structure", depth_s=depth).structure
    ch = [c.out_channels for c in s.convs]
    assert len(ch) == depth and ch[:2] == [32, 32] and ch[-1] == 128
    assert ch == sorted(ch)


def test_pooling_after_every_other_layer_from_the_second():
    m = build_model("composite")
    sizes = {}

    def record(key):
        def hook(module, inputs, output):
            sizes[key] = inputs[0].shape[2:]

        return hook

    for branch, net in (("a", m.appearance), ("s", m.structure)):
        for i, conv in enumerate(net.convs):
            conv.register_forward_hook(record((branch, i)))
    m(torch.rand(1, 3, 128, 128), torch.rand(1, 64, 64, 32))
    for i in range(12):  # layers 1, 2 at full size; pooled after 2, 4, 6, ...
        assert tuple(sizes[("a", i)]) == (128 >> (i // 2),) * 2
    for i in range(9):
        assert tuple(sizes[("s", i)]) == (64 >> (i // 2), 64 >> (i // 2), 32 >> (i // 2))


def test_max_pool_in_appearance_and_average_pool_in_structure():
    m = build_model("composite")
    assert m.appearance.pool.__name__ == "max_pool2d"
    assert m.structure.pool.__name__ == "avg_pool3d"


@pytest.mark.parametrize(
    "fusion,dim_f,dim",
    [
        ("concat", None, 256),
        ("weighted", None, 256),
        ("linear", 64, 64),
        ("linear", None, 256),
        ("mlp", None, 256),
        ("mlp", 32, 32),
    ],
)
def test_fusion_output_sizes(fusion, dim_f, dim):
    m = build_model("composite", fusion, dim_f=dim_f)
    out = m(torch.rand(2, 3, 48, 64), torch.rand(2, 32, 32, 16))
    assert out.shape == (2, dim) and m.dim == dim


def test_fusion_values():
    """concat [g_A, g_S]; weighted [w_A g_A, w_S g_S] (w starts at ones); linear W_c [g_A, g_S]
    without a bias; mlp two ReLU layers on [g_A, g_S]."""
    g_a, g_s = torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, -1.0]])
    assert build_model("composite", "concat", c_f=2).fuse(g_a, g_s).tolist() == [[1, 2, 3, -1]]
    weighted = build_model("composite", "weighted", c_f=2)
    assert weighted.w.tolist() == [1, 1]
    with torch.no_grad():
        weighted.w.copy_(torch.tensor([2.0, -0.5]))
    assert weighted.fuse(g_a, g_s).tolist() == [[2, 4, -1.5, 0.5]]
    linear = build_model("composite", "linear", dim_f=2, c_f=2)
    assert linear.head.bias is None
    with torch.no_grad():
        linear.head.weight.copy_(torch.tensor([[1.0, 0, 0, 1], [0, 1, -1, 0]]))
    assert linear.fuse(g_a, g_s).tolist() == [[1 - 1, 2 - 3]]
    assert linear.fuse(torch.zeros(1, 2), torch.zeros(1, 2)).tolist() == [[0, 0]]  # no bias
    mlp = build_model("composite", "mlp", dim_f=3, c_f=2)
    first, last = mlp.head[0], mlp.head[2]
    want = torch.relu(last(torch.relu(first(torch.tensor([[1.0, 2, 3, -1]])))))
    assert torch.equal(mlp.fuse(g_a, g_s), want)


def test_weighted_fusion_scales_each_branch():
    torch.manual_seed(0)
    m = build_model("composite", "weighted")
    with torch.no_grad():
        m.w.copy_(torch.tensor([0.5, 3.0]))
        images, grids = torch.rand(2, 3, 32, 32), torch.rand(2, 16, 16, 8)
        g_a, g_s = m.appearance(images), m.structure(grids)
        torch.testing.assert_close(m(images, grids), torch.cat([0.5 * g_a, 3.0 * g_s], 1))


def test_c_f_256_and_single_modalities():
    m = build_model("composite", c_f=256)
    assert m(torch.rand(1, 3, 32, 32), torch.rand(1, 16, 16, 8)).shape == (1, 512)
    a = build_model("appearance")
    assert a.structure is None and a(torch.rand(3, 3, 40, 30), None).shape == (3, 128)
    s = build_model("structure")
    assert s.appearance is None and s(None, torch.rand(3, 20, 20, 10)).shape == (3, 128)
    with pytest.raises(ValueError):
        build_model("composite", "concat", dim_f=64)  # concat cannot change the size


@pytest.mark.parametrize(
    "img,grid", [((37, 53), (10, 12, 5)), ((1, 1), (1, 1, 1)), ((240, 320), (96, 96, 48))]
)
def test_arbitrary_input_sizes(img, grid):
    m = build_model("composite")
    with torch.no_grad():
        out = m(torch.rand(1, 3, *img), torch.rand(1, *grid))
    assert out.shape == (1, 256) and torch.isfinite(out).all()


@pytest.mark.parametrize("fusion", FUSIONS)
def test_gradients_reach_both_branches(fusion):
    torch.manual_seed(0)
    m = build_model("composite", fusion, dim_f=32 if fusion in ("linear", "mlp") else None)
    a, b = m(torch.rand(2, 3, 32, 32), torch.rand(2, 16, 16, 8)).split(1)
    (a - b).abs().sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    for branch in (m.appearance, m.structure):
        assert branch.convs[0].weight.grad.abs().sum() > 0
    if fusion == "weighted":
        assert (m.w.grad != 0).all()


@pytest.mark.parametrize("branch", ["appearance", "structure"])
def test_initial_descriptors_tell_inputs_apart(branch):
    # Without normalisation layers, PyTorch's default initialisation shrinks the activations
    # layer by layer: a fresh branch then gives nearly the same descriptor for every input (the
    # spread across inputs is 1e-5 of the descriptor's size; He initialisation: about 3e-2).
    torch.manual_seed(0)
    net = build_model(modality=branch)
    x = (
        torch.rand(16, 3, 96, 72)
        if branch == "appearance"
        else (torch.rand(16, 32, 32, 16) < 0.1).float()
    )
    with torch.no_grad():
        d = net(x, None) if branch == "appearance" else net(None, x)
    assert d.std(0).mean() > 3e-3 * d.abs().mean()

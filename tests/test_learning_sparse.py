"""The sparse structure inference equals the dense network."""

import pytest
import torch

from learning import build_model
from learning.sparse import SparseStructure


@pytest.mark.parametrize(
    "shape,layers",
    [((13, 10, 7), 1), ((13, 10, 7), 2), ((32, 32, 16), 2), ((32, 32, 16), 4), ((3, 1, 2), 2)],
)
def test_sparse_equals_dense(shape, layers):
    torch.manual_seed(0)
    net = build_model("structure").structure.eval()
    with torch.no_grad():  # non-trivial biases, so the empty grid's activations are not zero
        for conv in net.convs:
            conv.bias.uniform_(-0.1, 0.1)
    grids = (torch.rand(3, *shape) < 0.05).float() * torch.rand(3, *shape) * 3  # like ptc / so
    grids[1] = 0  # an empty grid
    with torch.no_grad():
        ref = net(grids)
    got = SparseStructure(net, layers)(grids)
    assert got.shape == ref.shape
    assert torch.allclose(got, ref, rtol=1e-4, atol=1e-6)
    got_bf16 = None
    with torch.autocast("cpu", dtype=torch.bfloat16):  # the dense rest in bf16 still works
        got_bf16 = SparseStructure(net, layers)(grids)
    assert torch.allclose(got_bf16.float(), ref, rtol=0.05, atol=1e-3)

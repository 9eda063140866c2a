"""Exact inference of the structure branch on mostly-empty grids (recon grids are ~1 % occupied).

An activation is written as the activation of the *empty* grid (computed once per grid shape)
plus a sparse difference: a voxel differs from the empty grid's only within the receptive field
of an occupied voxel. The first `layers` convolutions are computed on those voxels alone, as one
gather + matrix product (im2col over the active voxels); avg-pooling, being linear, is applied
to the difference directly. Then the activation is made dense again and the remaining layers run
as usual. The result equals StructureNet.forward up to float rounding.

The first two layers run at full resolution and hold half the branch's FLOPs (layer 2 is
32 -> 32 channels on every voxel); they are where sparsity pays.
"""

import itertools

import numpy as np
import torch
import torch.nn.functional as F

from .networks import _pool

_OFFSETS = np.array(list(itertools.product(range(3), repeat=3)))  # (kd, kh, kw), conv weight order


class SparseStructure:
    """sparse(grids (B, X, Y, Z)) -> (B, c_f), equal to `net(grids)` for a StructureNet `net`
    whose weights no longer change (the empty-grid activations are cached per grid shape)."""

    def __init__(self, net, layers=2):
        self.net, self.layers = net, layers
        self._background = {}
        self._lowp = False

    def _empty(self, shape):
        """Per sparse layer: pre-activation z and activation a of the empty grid (X, Y, Z, C),
        and the activation handed to the next layer (pooled where the layer pools) (C, ...)."""
        if shape not in self._background:
            x, out = torch.zeros(1, 1, *shape), []
            for i in range(self.layers):
                z = self.net.convs[i](x)
                a = F.relu(z)
                x = _pool(a, self.net.pool) if i % 2 == 1 else a
                out.append(
                    (
                        z[0].permute(1, 2, 3, 0).contiguous(),
                        a[0].permute(1, 2, 3, 0).contiguous(),
                        x[0],
                    )
                )
            self._background[shape] = out
        return self._background[shape]

    def __call__(self, grids):
        with torch.no_grad():
            # Under a bfloat16 autocast the gathers and products run in bfloat16 (half the
            # memory traffic; they are memory-bound), the empty-grid parts stay fp32.
            self._lowp = torch.is_autocast_enabled(grids.device.type)
            with torch.autocast(grids.device.type, enabled=False):
                x = torch.stack([self._one(g.float()) for g in grids])
            if self._lowp:
                x = x.contiguous(memory_format=torch.channels_last_3d)
            for i in range(self.layers, len(self.net.convs)):
                x = F.relu(self.net.convs[i](x))
                if i % 2 == 1:
                    x = _pool(x, self.net.pool)
            return x.mean(dim=(2, 3, 4))

    def _one(self, grid):
        shape = tuple(grid.shape)
        background = self._empty(shape)
        coords = torch.nonzero(grid)  # active voxels and their difference
        delta = grid[tuple(coords.T)].unsqueeze(1)
        for i in range(self.layers):
            conv = self.net.convs[i]
            bg_z, bg_a, _ = background[i]
            coords, delta = self._conv(conv, coords, delta, shape, bg_z, bg_a)
            if i % 2 == 1:
                coords, delta, shape = self._pool(coords, delta, shape)
        dense = background[self.layers - 1][2].clone()
        dense[:, coords[:, 0], coords[:, 1], coords[:, 2]] += delta.T
        return dense

    def _conv(self, conv, coords, delta, shape, bg_z, bg_a):
        mask = torch.zeros(1, 1, *shape)
        mask[0, 0][tuple(coords.T)] = 1
        out = torch.nonzero(F.max_pool3d(mask, 3, 1, 1)[0, 0] > 0)  # voxels the change reaches
        index = torch.full(tuple(s + 2 for s in shape), len(coords), dtype=torch.long)
        index[tuple((coords + 1).T)] = torch.arange(len(coords))
        offs = torch.from_numpy(_OFFSETS)
        nbr = index[tuple((out[:, None, :] + offs[None]).permute(2, 0, 1))]  # (m, 27)
        rows = torch.cat([delta, delta.new_zeros(1, delta.shape[1])])
        w = conv.weight.permute(2, 3, 4, 1, 0).reshape(27 * conv.in_channels, conv.out_channels)
        if self._lowp:
            rows, w = rows.bfloat16(), w.bfloat16()
        z_delta = (rows[nbr].reshape(len(out), 27 * conv.in_channels) @ w).float()
        at = tuple(out.T)
        a = F.relu(bg_z[at] + z_delta)
        d = a - bg_a[at]
        keep = d.abs().amax(1) > 0  # equal to the empty grid's again: drop (exact)
        return out[keep], d[keep]

    @staticmethod
    def _pool(coords, delta, shape):
        k = torch.tensor([min(2, s) for s in shape])
        size = torch.tensor(shape)
        q = coords // k
        new_shape = tuple(int(v) for v in -(-size // k))
        # avg_pool3d(ceil_mode) divides by the part of each window inside the grid
        div = torch.minimum(k, size - q * k).prod(1).float()
        lin = (q[:, 0] * new_shape[1] + q[:, 1]) * new_shape[2] + q[:, 2]
        uq, inv = torch.unique(lin, return_inverse=True)
        pooled = delta.new_zeros(len(uq), delta.shape[1]).index_add_(0, inv, delta / div[:, None])
        qc = torch.stack(
            [
                uq // (new_shape[1] * new_shape[2]),
                uq // new_shape[2] % new_shape[1],
                uq % new_shape[2],
            ],
            1,
        )
        return qc, pooled, new_shape

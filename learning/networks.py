"""The compound network of Oertel et al. (Section III-A): a 2D CNN on the image, a 3D CNN on the
voxel grid, global average pooling to c_f each, and an optional fusion into one descriptor."""

import torch
import torch.nn as nn
import torch.nn.functional as F

MODALITIES = ("composite", "appearance", "structure")
FUSIONS = ("concat", "weighted", "linear", "mlp")
STRUCTURE_DEPTHS = (6, 8, 9, 10, 12)


def appearance_channels(c_f=128):
    """12 layers: 64 for the first six, 128 after; the last one gives the c_f-dim descriptor."""
    return [64] * 6 + [128] * 5 + [c_f]


def structure_channels(depth_s=9, c_f=128):
    """32, 32, then 64 for the next four (fewer when the network is shallow), 128 for the rest;
    depth 9 is the paper's 32, 32, 64, 64, 64, 64, 128, 128, 128. The last layer gives c_f."""
    if depth_s not in STRUCTURE_DEPTHS:
        raise ValueError(f"depth_s must be one of {STRUCTURE_DEPTHS}, got {depth_s}")
    n64 = min(4, depth_s - 4)
    return ([32, 32] + [64] * n64 + [128] * (depth_s - 2 - n64))[:-1] + [c_f]


def _pool(x, fn):
    # 2x2(x2) non-overlapping pooling; a dimension already down to 1 is left as it is, so that
    # any input size works (the paper's point of global average pooling).
    k = tuple(min(2, s) for s in x.shape[2:])
    return fn(x, k, k, ceil_mode=True)


class _Branch(nn.Module):
    """Convolutions with ReLU, pooling after every other layer starting with the 2nd, then GAP."""

    def __init__(self, conv, in_ch, channels, pool):
        super().__init__()
        self.convs = nn.ModuleList()
        for out_ch in channels:
            self.convs.append(conv(in_ch, out_ch, 3, padding=1))
            # He initialisation: with PyTorch's default the activations shrink about 2.5x a
            # layer, so a 12-layer ReLU stack without normalisation starts (and after a short
            # training stays) near a constant output (BENCHMARKS.md, "initialisation").
            nn.init.kaiming_normal_(self.convs[-1].weight, mode="fan_in", nonlinearity="relu")
            nn.init.zeros_(self.convs[-1].bias)
            in_ch = out_ch
        self.pool = pool
        self.dim = channels[-1]

    def forward(self, x):
        for i, conv in enumerate(self.convs):
            x = F.relu(self.convolve(conv, x))
            if i % 2 == 1:
                x = _pool(x, self.pool)
        return x.mean(dim=tuple(range(2, x.dim())))

    def convolve(self, conv, x):
        return conv(x)


class AppearanceNet(_Branch):
    """g_A: (B, 3, H, W) float image -> (B, c_f)."""

    def __init__(self, c_f=128):
        super().__init__(nn.Conv2d, 3, appearance_channels(c_f), F.max_pool2d)


class StructureNet(_Branch):
    """g_S: (B, X, Y, Z) voxel grid (or (B, 1, X, Y, Z)) -> (B, c_f)."""

    def __init__(self, depth_s=9, c_f=128):
        super().__init__(nn.Conv3d, 1, structure_channels(depth_s, c_f), F.avg_pool3d)

    def forward(self, x):
        return super().forward(x.unsqueeze(1) if x.dim() == 4 else x)

    def convolve(self, conv, x):
        # Under a bfloat16 autocast, a grid already pooled thinner than the kernel (depth 1 or 2
        # at 32x32x16) runs in fp32: oneDNN's bf16 backward-weights kernel for such shapes on
        # CPUs without native bf16 (jit_bf16:avx512_core) reads uninitialised memory, so its
        # gradients change from run to run and turn NaN. These layers cost next to nothing.
        if min(x.shape[2:]) < 3 and torch.is_autocast_enabled(x.device.type):
            with torch.autocast(x.device.type, enabled=False):
                return conv(x.float())
        return conv(x)


class PlaceNet(nn.Module):
    """f(I, G). forward(images, grids) -> (B, dim) descriptors; the input of a missing branch may
    be None. `appearance` / `structure` are the branches (None when the modality lacks one)."""

    def __init__(self, modality="composite", fusion="concat", dim_f=None, c_f=128, depth_s=9):
        super().__init__()
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {MODALITIES}, got {modality!r}")
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        self.modality, self.fusion = modality, fusion
        self.appearance = AppearanceNet(c_f) if modality != "structure" else None
        self.structure = StructureNet(depth_s, c_f) if modality != "appearance" else None
        self.w = None
        self.head = None
        if modality == "composite":
            if fusion == "weighted":
                self.w = nn.Parameter(torch.ones(2))  # w_A, w_S
            elif fusion == "linear":
                self.head = nn.Linear(2 * c_f, dim_f or 2 * c_f, bias=False)  # W_c
            elif fusion == "mlp":
                self.head = nn.Sequential(
                    nn.Linear(2 * c_f, 256), nn.ReLU(), nn.Linear(256, dim_f or 256), nn.ReLU()
                )
            elif dim_f not in (None, 2 * c_f):
                raise ValueError(
                    f"fusion {fusion!r} gives 2*c_f = {2 * c_f} dimensions; "
                    f"dim_f = {dim_f} needs fusion 'linear' or 'mlp'"
                )
        elif dim_f not in (None, c_f):
            raise ValueError(
                f"a single-modality descriptor has c_f = {c_f} dimensions, not {dim_f}"
            )
        self.dim = (
            c_f if modality != "composite" else (dim_f or (256 if fusion == "mlp" else 2 * c_f))
        )

    @property
    def uses_images(self):
        return self.appearance is not None

    @property
    def uses_grids(self):
        return self.structure is not None

    def forward(self, images=None, grids=None):
        return self.fuse(
            self.appearance(images) if self.appearance is not None else None,
            self.structure(grids) if self.structure is not None else None,
        )

    def fuse(self, g_a, g_s):
        """The descriptor from the branch outputs g_A, g_S (the one a modality lacks is None)."""
        if self.modality == "appearance":
            return g_a
        if self.modality == "structure":
            return g_s
        if self.w is not None:
            g_a, g_s = self.w[0] * g_a, self.w[1] * g_s
        f = torch.cat([g_a, g_s], dim=1)
        return self.head(f) if self.head is not None else f


def build_model(modality="composite", fusion="concat", dim_f=None, c_f=128, depth_s=9):
    """The descriptor network of the paper; see PlaceNet."""
    return PlaceNet(modality, fusion, dim_f, c_f, depth_s)

"""VGG16 convolutional layers (Simonyan & Zisserman 2015), written out because torchvision is
unavailable here. Module indices equal torchvision's `vgg16().features`, so that state dicts of
pytorch-NetVlad (`encoder.<i>.weight`, its `features[:-2]`) load unchanged."""

import copy

import cv2
import numpy as np
import torch
from torch import nn

from learning import precision as P

# Channels per conv, "M" a 2x2 max-pool (configuration D).
_CFG = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def vgg16_features(conv5_relu=False):
    """VGG16 up to conv5_3: without its ReLU (NetVLAD's `features[:-2]`, 29 modules) or with
    it (30 modules, the activations Multi-Process Fusion reads). Kaiming-initialised."""
    layers, c = [], 3
    for v in _CFG:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            conv = nn.Conv2d(c, v, 3, padding=1)
            nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu")
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.ReLU(inplace=True)]
            c = v
    return nn.Sequential(*layers[: 30 if conv5_relu else 29])


def conv5_parameters(features):
    """Parameters of conv5_1..conv5_3 (modules 24, 26, 28), the ones NetVLAD fine-tunes."""
    return [p for i in (24, 26, 28) for p in features[i].parameters()]


def to_tensor(images, size):
    """Batch (N x 3 x h x w) float tensor of RGB uint8 images resized to `size` (h, w),
    ImageNet-normalised."""
    h, w = size
    arr = np.stack(
        [cv2.resize(np.asarray(im), (w, h), interpolation=cv2.INTER_AREA) for im in images]
    )
    x = torch.from_numpy(arr).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def set_precision(requested, net, size, batch, name):
    """learning.precision's Choice for running `net` on (batch, 3, h, w) images of `size` (h, w)
    (auto times both precisions on this network where bf16 is native); `net` is laid out for it."""
    x = torch.rand(batch, 3, *size, generator=torch.Generator().manual_seed(0))

    def timed(p):
        m = in_precision(copy.deepcopy(net), p)
        return lambda: _no_grad_forward(m, x, p)

    choice = P.choose(
        requested, "cpu", key=(name, tuple(size), batch), probe=lambda: P.time_both(timed)
    )
    in_precision(net, choice.precision)
    return choice


def in_precision(net, precision):
    """`net` laid out for `precision`: channels-last for bf16 (what oneDNN's AMX kernels read).
    Outside inference mode even when called in it, so that the weights stay trainable."""
    with torch.inference_mode(False):
        return net.to(memory_format=torch.channels_last) if precision == "bf16" else net


def forward(net, x, precision):
    """net(x) as float32, computed in `precision` ("fp32" | "bf16" autocast)."""
    if precision == "bf16":
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
        return net(x).float()


def _no_grad_forward(net, x, precision):
    with torch.inference_mode():
        return forward(net, x, precision)

"""Which floating-point precision the networks run in: "auto" (the default everywhere), "fp32"
or "bf16".

bfloat16 pays only where the hardware computes it natively: AMX or AVX512_BF16 on an x86 CPU,
a CUDA device that supports it. Elsewhere oneDNN emulates it: 1.4-3.3x slower than fp32
(BENCHMARKS.md), and its emulated 3D backward-weights kernel reads uninitialised memory for
thin inputs (see networks.StructureNet.convolve). "auto" therefore picks fp32
unless the capability is native, and then times the network's own layer shapes both ways
(`probe`) and keeps bf16 only when it is clearly faster. The decision is made once per process
and per probe key; an explicit "fp32" / "bf16" is always obeyed.

    choice = choose("auto", device, probe=lambda: timings(...), key=("appearance", shape))
    choice.precision  # "bf16"
    choice.reason     # "native bf16 (amx_bf16): measured 11 ms bf16 against 29 ms fp32"
    with autocast(choice, device): ...
"""

import copy
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

PRECISIONS = ("auto", "fp32", "bf16")
_NATIVE_FLAGS = ("amx_bf16", "avx512_bf16")
# ONEDNN_MAX_CPU_ISA values that still allow oneDNN's native bf16 instructions
_NATIVE_ISAS = (
    "AVX512_CORE_BF16",
    "AVX512_CORE_AMX",
    "AVX512_CORE_AMX_FP16",
    "AVX10_1_512_AMX",
    "AVX10_1_512_AMX_FP16",
    "AVX10_2_512_AMX_2",
    "ALL",
    "DEFAULT",
)
FASTER = 0.85  # auto keeps bf16 only when it takes under this share of fp32's time


@dataclass(frozen=True)
class Capability:
    """Whether `device` computes bfloat16 natively, and the evidence."""

    device: str
    native_bf16: bool
    why: str


@dataclass(frozen=True)
class Choice:
    precision: str  # fp32 | bf16
    reason: str

    def as_dict(self):
        return {"precision": self.precision, "reason": self.reason}


def cpu_flags(path="/proc/cpuinfo"):
    """The CPU's feature flags (empty where /proc/cpuinfo does not exist, e.g. macOS)."""
    try:
        text = Path(path).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def detect(device="cpu"):
    """The Capability of a torch device: CUDA asks the driver; a CPU is native when it has AMX-BF16
    or AVX512_BF16 and ONEDNN_MAX_CPU_ISA does not forbid them."""
    device = torch.device(device)
    if device.type == "cuda":
        ok = torch.cuda.is_bf16_supported()
        return Capability(
            "cuda",
            ok,
            f"{torch.cuda.get_device_name(device)} {'supports' if ok else 'does not support'} bf16",
        )
    if device.type != "cpu":
        return Capability(device.type, False, f"no bf16 probe for {device.type}")
    have = sorted(cpu_flags() & set(_NATIVE_FLAGS))
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    if have and isa and isa not in _NATIVE_ISAS:
        return Capability(
            "cpu", False, f"ONEDNN_MAX_CPU_ISA={isa} keeps oneDNN off {', '.join(have)}"
        )
    if have:
        return Capability("cpu", True, f"native bf16 ({', '.join(have)})")
    return Capability(
        "cpu", False, "no AMX-BF16 or AVX512_BF16 on this CPU: bf16 would be emulated"
    )


_decided = {}


def choose(requested, device="cpu", probe=None, key=None, capability=None):
    """The Choice for `requested` ("auto" | "fp32" | "bf16") on `device`. For "auto" on a native
    device, `probe()` -> (fp32 seconds, bf16 seconds) decides; the answer is cached under `key`
    for the rest of the process. `capability` replaces detection (tests, other machines)."""
    if requested not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {requested!r}")
    device = torch.device(device)
    cap = capability or _capability(device)
    if requested != "auto":
        if requested == "bf16" and not cap.native_bf16:
            warnings.warn(
                f"precision bf16 was asked for, but {cap.why}: slower than fp32 here", stacklevel=2
            )
        return Choice(requested, "asked for")
    if not cap.native_bf16:
        return Choice("fp32", cap.why)
    if probe is None:
        return Choice("bf16", cap.why)
    cache_key = (device.type, cap, key)
    if key is None or cache_key not in _decided:
        t32, t16 = probe()
        pick = "bf16" if t16 < FASTER * t32 else "fp32"
        _decided[cache_key] = Choice(
            pick, f"{cap.why}: measured {1e3 * t16:.0f} ms bf16 against {1e3 * t32:.0f} ms fp32"
        )
    return _decided[cache_key]


_capabilities = {}


def _capability(device):
    if device.type not in _capabilities:
        _capabilities[device.type] = detect(device)
    return _capabilities[device.type]


def autocast(choice, device):
    """The autocast context of a Choice (or a precision string)."""
    precision = choice.precision if isinstance(choice, Choice) else choice
    return torch.autocast(
        torch.device(device).type, dtype=torch.bfloat16, enabled=precision == "bf16"
    )


def time_both(fn_of_precision, repeats=2):
    """(fp32 seconds, bf16 seconds): the best of `repeats` calls of fn_of_precision(p)() after one
    warm-up each (oneDNN builds its kernels on the first call)."""
    out = []
    for p in ("fp32", "bf16"):
        fn = fn_of_precision(p)
        fn()
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        out.append(best)
    return tuple(out)


def training_probe(model, image_shape, grid_shape, device, batch=8):
    """probe() for training: forward + backward of a copy of `model` on random inputs of the
    branch's own shapes (image_shape (3, H, W), grid_shape (X, Y, Z); None where unused). Leaves
    the model and torch's global random state untouched."""

    def probe():
        net = copy.deepcopy(model).to(device).train()
        images, grids = random_inputs(net, image_shape, grid_shape, batch, device)

        def step(p):
            def run():
                with autocast(p, device):
                    out = net(images, grids)
                out.float().sum().backward()
                net.zero_grad(set_to_none=True)

            return run

        return time_both(step)

    return probe


def inference_probe(make_fn, model, inputs):
    """probe() for inference: make_fn(model copy, precision) -> fn(*inputs) (as
    descriptors.descriptor_fn builds it), timed on `inputs` (see random_inputs)."""

    def probe():
        def call(p):
            fn = make_fn(copy.deepcopy(model), p)
            return lambda: fn(*inputs)

        return time_both(call)

    return probe


def random_inputs(model, image_shape, grid_shape, batch, device):
    """(images | None, grids | None) of the given shapes for a descriptor model, drawn from a
    generator of their own (torch's global random state is left alone)."""
    g = torch.Generator().manual_seed(0)
    images = (
        (torch.rand(batch, *image_shape, generator=g) - 0.5).to(device)
        if model.uses_images and image_shape
        else None
    )
    grids = (
        (torch.rand(batch, *grid_shape, generator=g) < 0.05).float().to(device)
        if model.uses_grids and grid_shape
        else None
    )
    return images, grids

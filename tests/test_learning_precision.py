"""Precision "auto": fp32 unless bf16 is native and measured faster; explicit choices win; the
choice is recorded in the run; bf16 training of the structure branch is deterministic even where
oneDNN emulates bf16."""

import os
import subprocess
import sys
import textwrap
import time

import pytest
import torch
from test_learning_train import logged

from learning import checkpoint
from learning import precision as P
from learning.config import StageConfig, TrainConfig, load_config
from learning.mining import MiningConfig
from learning.toy import toy_samples
from learning.train import train_samples

NATIVE = P.Capability("cpu", True, "native bf16 (amx_bf16)")
EMULATED = P.Capability(
    "cpu", False, "no AMX-BF16 or AVX512_BF16 on this CPU: bf16 would be emulated"
)


def test_auto_is_fp32_without_native_bf16_and_never_probes():
    def probe():
        raise AssertionError("no probe where bf16 is not native")

    c = P.choose("auto", "cpu", probe=probe, capability=EMULATED)
    assert c.precision == "fp32" and "emulated" in c.reason


def test_auto_takes_bf16_only_when_it_measures_faster():
    assert P.choose("auto", probe=lambda: (0.030, 0.012), capability=NATIVE).precision == "bf16"
    slow = P.choose("auto", probe=lambda: (0.030, 0.029), capability=NATIVE)
    assert slow.precision == "fp32" and "29 ms bf16 against 30 ms fp32" in slow.reason


def test_auto_decides_once_per_key():
    calls = []

    def probe():
        calls.append(1)
        return 1.0, 0.5

    for _ in range(3):
        assert (
            P.choose("auto", probe=probe, key=("test-once",), capability=NATIVE).precision == "bf16"
        )
    assert len(calls) == 1


def test_an_explicit_precision_wins():
    assert P.choose("fp32", capability=NATIVE, probe=lambda: (1.0, 0.1)).precision == "fp32"
    with pytest.warns(UserWarning, match="slower than fp32"):
        assert P.choose("bf16", capability=EMULATED).precision == "bf16"
    with pytest.raises(ValueError, match="auto, fp32, bf16"):
        P.choose("fp16")


def test_detection_reads_the_flags_and_respects_onednn_max_cpu_isa(monkeypatch):
    monkeypatch.setattr(P, "cpu_flags", lambda: {"avx512f", "amx_bf16", "amx_tile"})
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    assert P.detect("cpu").native_bf16
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE")
    cap = P.detect("cpu")
    assert not cap.native_bf16 and "ONEDNN_MAX_CPU_ISA" in cap.why
    monkeypatch.setattr(P, "cpu_flags", lambda: {"avx2", "fma"})
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")
    assert not P.detect("cpu").native_bf16


def _config(**kw):
    base = dict(
        optimizer="adam",
        log_every=5,
        val_every=10,
        checkpoint_every=10,
        modality="structure",
        mining=MiningConfig(k_start=12, k_max=24, n_start=8),
        structure=StageConfig(6, 12, 2e-3),
    )
    return TrainConfig(**{**base, **kw})


def test_the_run_records_its_precision_and_a_resume_keeps_it(tmp_path, monkeypatch):
    monkeypatch.setattr(P, "_capabilities", {"cpu": EMULATED})
    train = toy_samples(traversals=2, length_m=30, seed=0)
    with logged() as lines:
        train_samples(_config(), train, None, tmp_path / "a")
    rec = load_config(tmp_path / "a" / "config.toml").resolved_precision["structure"]
    assert rec == {"requested": "auto", "precision": "fp32", "reason": EMULATED.why}
    assert any("precision fp32" in line for line in lines)
    # the older key wins over precision, and is recorded as what was asked for
    train_samples(_config(bf16=False, precision="bf16"), train, None, tmp_path / "b")
    assert (
        load_config(tmp_path / "b" / "config.toml").resolved_precision["structure"]["precision"]
        == "fp32"
    )
    # a resume on a machine that now answers differently continues in the run's own precision
    monkeypatch.setattr(P, "_capabilities", {"cpu": NATIVE})
    monkeypatch.setattr(P, "_decided", {})
    train_samples(
        _config(structure=StageConfig(8, 12, 2e-3)),
        train,
        None,
        tmp_path / "a",
        resume=True,
    )
    assert (
        load_config(tmp_path / "a" / "config.toml").resolved_precision["structure"]["precision"]
        == "fp32"
    )
    assert checkpoint.load(tmp_path / "a" / "structure" / "last.pt")["state"]["it"] == 8


EMULATED_BF16_STEPS = textwrap.dedent("""
    import torch
    from learning.networks import StructureNet
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = StructureNet()
    # small (6 grids of 16^3: emulated bf16 is slow, minutes at 12 x 32x32x16 on AVX2), and still
    # deep enough for the layers of depth 1-2 where the bug was found (batches of 6-36)
    grids = (torch.rand(6, 16, 16, 16, generator=torch.Generator().manual_seed(1)) < 0.05).float()
    grads = []
    for trial in range(3):
        junk = [torch.full((1000 + 37 * trial, 1000), float("nan")) for _ in range(3)]
        del junk          # freed memory full of NaN: what an uninitialised read would pick up
        net.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = net(grids)
        (out.float() * torch.linspace(0, 1, out.numel()).view_as(out)).sum().backward()
        grads.append(torch.cat([p.grad.flatten() for p in net.parameters()]))
    assert all(torch.isfinite(g).all() for g in grads), "non-finite gradients"
    same = all(torch.equal(grads[0], g) for g in grads[1:])
    assert same, "gradients differ between identical steps"
    print("ok")
""")


def test_bf16_structure_training_is_deterministic_where_bf16_is_emulated():
    """oneDNN's emulated bf16 backward-weights kernel (CPUs without AVX512_BF16, here forced by
    ONEDNN_MAX_CPU_ISA) reads uninitialised memory for 3D inputs of depth < 3; the network keeps
    those layers in fp32, so identical steps give identical, finite gradients."""
    env = {**os.environ, "ONEDNN_MAX_CPU_ISA": "AVX512_CORE"}
    r = subprocess.run(
        [sys.executable, "-c", EMULATED_BF16_STEPS],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-2000:]


def test_training_probe_leaves_model_and_rng_alone():
    from learning import build_model

    model = build_model("appearance")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    state = torch.get_rng_state()
    events = []

    def record(module, inputs, out):  # travels into the probe's copy with the model
        events.append("bf16" if torch.is_autocast_enabled("cpu") else "fp32")
        out.register_hook(lambda grad: events.append("backward"))

    model.register_forward_hook(record)
    t0 = time.perf_counter()
    t32, t16 = P.training_probe(model, (3, 24, 32), None, "cpu", batch=2)()
    wall = time.perf_counter() - t0
    # a warm-up and two timed forward + backward steps in each precision, fp32 first
    assert events == ["fp32", "backward"] * 3 + ["bf16", "backward"] * 3
    # each time is the best of two calls that the probe's own duration includes: seconds, per call
    assert 0 < 2 * (t32 + t16) <= wall
    assert torch.equal(state, torch.get_rng_state())
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert all(p.grad is None for p in model.parameters())

"""Each baseline recognises places on a small pair of drives far above chance, plus checks of
their layers and stages against hand-computed values."""

import argparse

import numpy as np
import pytest
import torch

from core.errors import ConfigError, DataError, EvalError
from eval import baselines
from eval.baselines.mpf import observations, patch_normalize_minmax, select_methods, viterbi
from eval.baselines.netvlad import NetVLAD, NetVLADLayer
from learning.pca import PCA
from simworld.traversal import open_dataset


@pytest.fixture(scope="module")
def drives(tiny_dataset):
    """The rendered tiny dataset: database summer-sun, queries autumn-sun (40 frames 1 m apart
    on the same road), fitting on the night drive."""
    autumn, night, summer = open_dataset(tiny_dataset)
    images = {t: [t.image(i) for i in range(len(t))] for t in (autumn, night, summer)}
    return {
        "db": images[summer],
        "query": images[autumn],
        "train": images[night],
        "train_poses": night.poses,
        "positions": (autumn.poses[:, :3, 3], summer.poses[:, :3, 3]),
    }


CASES = {
    # PCA whitening is left out: fitted on 40 images it amplifies noise (tested on its own below)
    "netvlad": dict(
        image_size=(60, 80),
        num_clusters=16,
        pca_dim=None,
        iterations=3,
        batch_size=2,
        num_negatives=2,
    ),
    "densevlad": dict(vocabulary=64, pca_dim=None, step=6),
    "seqslam": dict(ds=10),
    "mpf": dict(cnn_size=(60, 80), hog_size=(120, 160), hog_cell=16, r_window=3),
}


@pytest.mark.parametrize("name", list(CASES))
def test_baseline_recognises_places(name, drives):
    b = baselines.get(name, **CASES[name])
    b.fit(drives["train"], drives["train_poses"])
    d = b.distances(drives["query"], drives["db"])
    n = len(drives["query"])
    assert d.shape == (n, len(drives["db"])) and not np.isnan(d).any()
    scorable = np.isfinite(d).any(1)  # SeqSLAM cannot score the first and last ds/2
    assert scorable.sum() >= n - 10
    # top-1 within 2.5 m of the query: chance is about 5 / 40
    q, db = drives["positions"]
    err = np.linalg.norm(q - db[np.argmin(d, axis=1)], axis=1)
    assert np.mean(err[scorable] < 2.5) > 0.5, (name, np.round(err, 1))
    if name in ("seqslam", "mpf"):  # their own match output agrees with the matrix
        out = b.match(drives["query"], drives["db"])
        ids = out[:, 0] if name == "seqslam" else out[0]  # (matches, ratios) / (ids, qualities)
        np.testing.assert_array_equal(ids[scorable], np.argmin(d, axis=1)[scorable])


def test_registry_and_bad_input():
    assert set(baselines.names()) == {"netvlad", "densevlad", "seqslam", "mpf"}
    with pytest.raises(ConfigError, match="unknown baseline"):
        baselines.get("bow")
    with pytest.raises(ConfigError, match="seqslam"):
        baselines.get("seqslam", speed=3)
    with pytest.raises(EvalError, match="HxWx3 uint8"):
        baselines.get("seqslam").distances([np.zeros((4, 4))], [np.zeros((4, 4, 3), np.uint8)])
    with pytest.raises(EvalError, match="fit"):
        baselines.get("densevlad").distances(
            [np.zeros((64, 64, 3), np.uint8)], [np.zeros((64, 64, 3), np.uint8)]
        )


def test_vlad_and_rootsift_hand_computed():
    from eval.baselines.densevlad import rootsift, vlad

    np.testing.assert_allclose(rootsift(np.array([[1.0, 3.0, 0.0]])), [[0.5, np.sqrt(0.75), 0.0]])
    centres = np.array([[1.0, 0.0], [0.0, 1.0]])
    desc = np.array([[0.8, 0.6], [1.0, 0.0], [0.0, 1.0]])  # two near centre 0, one on centre 1
    v = vlad(desc, centres)
    # cluster 0: residuals (-0.2, 0.6) + (0, 0) -> unit (-0.316, 0.949); cluster 1: zero residual
    r0 = np.array([-0.2, 0.6]) / np.hypot(0.2, 0.6)
    np.testing.assert_allclose(v, np.r_[r0, 0, 0], atol=1e-6)


def test_netvlad_layer_properties():
    torch.manual_seed(0)
    layer = NetVLADLayer(num_clusters=4, dim=8)
    x = torch.randn(2, 8, 3, 5)
    v = layer(x)
    assert v.shape == (2, 32)
    torch.testing.assert_close(v.norm(dim=1), torch.ones(2))
    # V_k = sum_i a_k(x_i) (x_i - c_k) on L2-normalised x, intra-normalised, then global L2
    xn = torch.nn.functional.normalize(x, dim=1).view(2, 8, -1)
    a = torch.softmax(torch.einsum("kd,ndp->nkp", layer.conv.weight[:, :, 0, 0], xn), dim=1)
    ref = torch.stack(
        [
            torch.stack(
                [(a[n, k] * (xn[n] - layer.centroids[k][:, None])).sum(1) for k in range(4)]
            )
            for n in range(2)
        ]
    )
    ref = torch.nn.functional.normalize(
        torch.nn.functional.normalize(ref, dim=2).view(2, -1), dim=1
    )
    torch.testing.assert_close(v, ref, atol=1e-5, rtol=1e-5)
    # alpha: -ln(0.01) / mean(top-1 - top-2 dot product), weights alpha * unit centre
    cents = np.eye(4, 8, dtype=np.float32) * 2
    desc = np.eye(8, dtype=np.float32)[:4]
    layer.init_params(cents, desc)
    alpha = -np.log(0.01) / 1.0
    np.testing.assert_allclose(
        layer.conv.weight[:, :, 0, 0].detach().numpy(), alpha * cents / 2, rtol=1e-6
    )


def test_netvlad_loads_pytorch_netvlad_checkpoint(tmp_path):
    src = NetVLAD(image_size=(32, 32), num_clusters=4, pca_dim=None, seed=1)
    state = {f"module.{k}": v for k, v in src.net.state_dict().items()}
    path = tmp_path / "checkpoint.pth.tar"
    torch.save(
        {
            "epoch": 3,
            "state_dict": state,
            "best_score": 0.9,
            "parsed_args": argparse.Namespace(num_clusters=4),
        },
        path,
    )
    dst = NetVLAD(image_size=(32, 32), num_clusters=4, pca_dim=None, seed=2, weights=str(path))
    assert dst.pretrained
    im = [np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)]
    np.testing.assert_allclose(dst.raw_descriptors(im), src.raw_descriptors(im), atol=1e-6)
    torch.save({"state_dict": {"foo": torch.zeros(1)}}, tmp_path / "bad.pth")
    with pytest.raises(DataError, match="not a pytorch-NetVlad checkpoint"):
        NetVLAD(weights=str(tmp_path / "bad.pth"))


@pytest.mark.parametrize("dual", [False, True])
def test_pca_whitening(dual):
    rng = np.random.default_rng(0)
    n, d = (200, 10) if not dual else (20, 300)
    x = rng.standard_normal((n, d)) * np.linspace(5, 1, d)
    pca = PCA(4).fit(x)
    y = (x - pca.mean) @ pca.W  # before the final L2: whitened, decorrelated
    np.testing.assert_allclose(np.cov(y.T, bias=True), np.eye(4), atol=1e-6)
    assert np.allclose(np.linalg.norm(pca.transform(x), axis=1), 1)
    with pytest.raises(EvalError, match="needs at least"):
        PCA(n).fit(x)


def test_viterbi_hand_computed():
    lo = np.log(0.001)
    logobs = np.log(np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9]]))
    delta, path = viterbi(logobs, max_velocity=1, low_prob=0.001)
    assert list(path) == [0, 1, 2]
    # delta_1(k) = max(delta_0(k-1), delta_0(k), max delta_0 + log 0.001) + logobs_1(k)
    d0 = logobs[0]
    expected = [
        max(d0[0], d0.max() + lo) + logobs[1, 0],
        max(d0[0], d0[1]) + logobs[1, 1],
        max(d0[1], d0[2], d0.max() + lo) + logobs[1, 2],
    ]
    np.testing.assert_allclose(delta[1], expected)
    # going backwards costs the low transition probability: the best paths never step back
    delta, path = viterbi(logobs[::-1], max_velocity=1, low_prob=0.001)
    assert np.all(np.diff(path) >= 0)
    assert delta[-1].max() == pytest.approx(np.log(0.9) + 2 * np.log(0.1))


def test_mpf_observations_and_method_selection():
    o = observations(np.array([[0.0, 1.0, 0.25]]), epsilon=0.001, threshold=0.5)
    np.testing.assert_allclose(o, [[0.999, 0.001, 0.749]])

    def peak(i):  # an observation row peaking at i
        return np.exp(-((np.arange(50) - i) ** 2) / 8.0)

    # three methods agree near 10, one is off at 40 -> the odd one (lowest O at 10) dropped
    assert select_methods([peak(10), peak(11), peak(40), peak(12)], r_window=3) == [0, 1, 3]
    # all agree, or none: all four fused
    assert select_methods([peak(10)] * 4, 3) == [0, 1, 2, 3]
    assert select_methods([peak(0), peak(10), peak(20), peak(30)], 3) == [0, 1, 2, 3]
    img = np.tile(np.arange(8.0), (8, 2))  # two blocks each ramp 0..7 -> 0..255
    np.testing.assert_allclose(
        patch_normalize_minmax(img, 8)[0, :8], np.round(np.arange(8) * 255 / 7)
    )


@pytest.mark.parametrize("name", ["netvlad", "mpf"])
def test_cnn_baselines_run_in_the_precision_chosen(name, drives, monkeypatch):
    """fp32 and bf16 give nearly the same descriptors; auto follows the hardware (here: told it
    has no native bf16) and the choice says why."""
    from learning import precision as P

    params = {k: v for k, v in CASES[name].items() if k != "iterations"}
    ims = drives["query"][:8]

    def features(precision):
        b = baselines.get(name, **params, precision=precision)
        f = b.raw_descriptors(ims) if name == "netvlad" else b.features(ims)["cnn"]
        return b.choice, f

    (c32, f32), (c16, f16) = features("fp32"), features("bf16")
    assert (c32.precision, c16.precision) == ("fp32", "bf16") and c16.reason == "asked for"
    cos = (f32 * f16).sum(1) / np.linalg.norm(f32, axis=1) / np.linalg.norm(f16, axis=1)
    assert cos.min() > 0.98 and not np.array_equal(f32, f16)
    monkeypatch.setattr(
        P, "_capabilities", {"cpu": P.Capability("cpu", False, "no native bf16 (test)")}
    )
    auto, f = features("auto")
    assert auto.precision == "fp32" and auto.reason == "no native bf16 (test)"
    np.testing.assert_array_equal(f, f32)

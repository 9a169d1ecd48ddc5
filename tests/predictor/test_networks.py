"""Networks: shapes, permutation invariance, T-Net identity start, BN fusion, FLOPs, goldens."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from services.predictor.networks import (
    CNN,
    CNNConfig,
    MinPNet,
    MinPNetConfig,
    OBBConfig,
    OBBNet,
    build_network,
    count_flops,
    fuse_batchnorm,
    make_config,
    obb_features,
)

SMALL_PNET = MinPNetConfig(widths=(16, 32, 64), tnet_widths=(8, 16, 32), tnet_mlp=(16, 8), mlp=(32, 16))
SMALL_CNN = CNNConfig(filters=(8, 16, 16), kernel_sizes=(3, 3, 3), pool_bins=4, mlp=(32, 16))


@pytest.fixture(autouse=True)
def _seed():
    state = torch.random.get_rng_state()
    torch.manual_seed(0)
    yield
    torch.random.set_rng_state(state)


@pytest.mark.parametrize("kind", ["cnn", "min_pnet"])
@pytest.mark.parametrize("batch", [1, 3])
def test_cloud_network_output_shape(kind, batch):
    cfg = SMALL_CNN if kind == "cnn" else SMALL_PNET
    net = build_network(kind, cfg).eval()
    with torch.inference_mode():
        y = net(torch.randn(batch, 300, 3))
    assert y.shape == (batch, 6) and y.dtype == torch.float32


def test_paper_default_shapes_at_3000_points():
    x = torch.randn(2, 3000, 3)
    for kind in ("cnn", "min_pnet"):
        with torch.inference_mode():
            assert build_network(kind).eval()(x).shape == (2, 6)
    with torch.inference_mode():
        assert OBBNet().eval()(torch.randn(2, 12)).shape == (2, 6)


_PNET: list[MinPNet] = []


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 200))
def test_min_pnet_is_permutation_invariant(seed, n):
    if not _PNET:
        torch.manual_seed(1)
        _PNET.append(MinPNet(SMALL_PNET).eval())
    net = _PNET[0]
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, n, 3, generator=g)
    perm = torch.randperm(n, generator=g)
    with torch.inference_mode():
        a, b = net(x), net(x[:, perm])
    # max pooling is exactly symmetric; the GEMMs see the same rows in another order
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_cnn_is_not_permutation_invariant_without_sorting():
    # Control for the property above: the CNN's kernels see index neighbours.
    net = CNN(CNNConfig(**{**SMALL_CNN.__dict__, "sort_by_height": False})).eval()
    x = torch.randn(1, 200, 3)
    with torch.inference_mode():
        a, b = net(x), net(x[:, torch.randperm(200)])
    assert (a - b).abs().max() > 1e-4


def test_tnet_starts_at_identity():
    net = MinPNet(SMALL_PNET).eval()
    x = torch.randn(4, 100, 3)
    with torch.inference_mode():
        T = net.tnet(x)
    torch.testing.assert_close(T, torch.eye(3).expand(4, 3, 3), atol=0.0, rtol=0.0)


@pytest.mark.parametrize("kind", ["cnn", "min_pnet", "obb"])
def test_fused_batchnorm_matches_eval(kind):
    over = {"point_bn": True, "head_bn": True} if kind != "obb" else {"head_bn": True}
    base = {"cnn": SMALL_CNN, "min_pnet": SMALL_PNET, "obb": OBBConfig()}[kind]
    cfg = type(base)(**{**base.__dict__, **over})
    net = build_network(kind, cfg)
    x = torch.randn(8, 200, 3) if kind != "obb" else torch.randn(8, 12)
    net.train()
    for _ in range(3):  # give the running statistics non-trivial values
        net(x * 2 + 0.5)
    net.eval()
    fused = fuse_batchnorm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in fused.modules())
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in net.modules())  # original untouched
    with torch.inference_mode():
        torch.testing.assert_close(fused(x), net(x), atol=1e-5, rtol=1e-4)


def test_flop_count_matches_closed_form():
    cfg = SMALL_PNET
    net = MinPNet(cfg)
    n = 500
    f = count_flops(net, torch.randn(1, n, 3)).gemm_flops

    def chain(cin, ws):
        tot = 0
        for w in ws:
            tot += cin * w
            cin = w
        return tot, cin

    t_pts, ct = chain(3, cfg.tnet_widths)
    t_mlp, cm = chain(ct, cfg.tnet_mlp)
    p_pts, cp = chain(3, cfg.widths)
    h_mlp, ch = chain(cp, cfg.mlp)
    expected = 2 * n * (t_pts + p_pts) + 2 * (t_mlp + cm * 9 + h_mlp + ch * 6) + 2 * n * 9
    assert f == expected


def test_make_config_rejects_unknown_options():
    with pytest.raises(ValueError, match="unknown min_pnet options"):
        make_config("min_pnet", width=3)
    with pytest.raises(ValueError, match="model kind"):
        make_config("resnet")
    assert make_config("min_pnet", widths=[8, 16]).widths == (8, 16)


def test_obb_features_of_a_known_box():
    rng = np.random.default_rng(0)
    # box 0.2 x 0.1 x 0.05 rotated 30 deg about z at (-0.4, 0.1, 0.025)
    u = rng.uniform(-0.5, 0.5, (4000, 3))
    face = rng.integers(0, 6, 4000)
    for k in range(3):
        u[face == 2 * k, k] = 0.5
        u[face == 2 * k + 1, k] = -0.5
    pts = u * [0.2, 0.1, 0.05]
    a = np.radians(30)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    pts = pts @ R.T + [-0.4, 0.1, 0.025]
    f = obb_features(pts)
    assert f.shape == (12,)
    f3d = obb_features(pts, "open3d")  # Open3D's box agrees to a few mm here
    np.testing.assert_allclose(f3d[:6], f[:6], atol=8e-3)
    np.testing.assert_allclose(f[:3], [-0.4, 0.1, 0.025], atol=2e-3)
    np.testing.assert_allclose(f[3:6], [0.2, 0.1, 0.05], atol=2e-3)
    np.testing.assert_allclose(np.abs(f[6:9]), np.abs(R[:, 0]), atol=1e-2)  # longest axis
    np.testing.assert_allclose(np.abs(f[9:12]), np.abs(R[:, 1]), atol=1e-2)
    # canonical sign: the largest component of each axis is positive
    assert f[6 + np.argmax(np.abs(f[6:9]))] > 0 and f[9 + np.argmax(np.abs(f[9:12]))] > 0


# Small seeded golden outputs: a change to the architecture, initialisation or the
# layer order shows up here. Regenerate deliberately (and say why in the commit).
GOLDEN = {
    "cnn": [-0.0671, -0.2108, -0.0811, 0.1536, 0.1924, -0.0050],
    "min_pnet": [0.2187, 0.2263, 0.0045, 0.0508, 0.0390, 0.1644],
    "obb": [0.1277, -0.1523, -0.1847, -0.0901, -0.1051, 0.2289],
}


def _golden_output(kind):
    torch.manual_seed(1234)
    cfg = {"cnn": SMALL_CNN, "min_pnet": SMALL_PNET, "obb": OBBConfig()}[kind]
    net = build_network(kind, cfg).eval()
    g = torch.Generator().manual_seed(99)
    x = torch.randn(1, 64, 3, generator=g) if kind != "obb" else torch.randn(1, 12, generator=g)
    with torch.inference_mode():
        return net(x)[0].tolist()


@pytest.mark.parametrize("kind", ["cnn", "min_pnet", "obb"])
def test_seeded_golden_outputs(kind):
    np.testing.assert_allclose(_golden_output(kind), GOLDEN[kind], atol=2e-4)


def test_sparse_max_backward_equals_dense_autograd(monkeypatch):
    from services.predictor import networks as nw

    net = MinPNet(MinPNetConfig(**{**SMALL_PNET.__dict__, "dropout": 0.0})).train()
    with torch.no_grad():  # move the T-Net off the identity so every path carries gradient
        net.tnet.out.weight.normal_(0, 0.1)
    x = torch.randn(4, 150, 3)
    y = torch.randn(4, 6)

    def grads():
        net.zero_grad()
        torch.nn.functional.mse_loss(net(x), y).backward()
        return {k: p.grad.clone() for k, p in net.named_parameters()}

    sparse = grads()
    monkeypatch.setattr(nw, "point_mlp_max", lambda layers, h: nw.point_max(layers(h)))
    dense = grads()
    for k in dense:
        torch.testing.assert_close(sparse[k], dense[k], atol=1e-6, rtol=1e-5)


def test_subsample_is_order_independent_with_exact_height_ties():
    from services.predictor.networks import subsample_points

    rng = np.random.default_rng(3)
    c = rng.normal(size=(1, 300, 3)).astype(np.float32)
    c[0, :, 2] = np.round(c[0, :, 2], 1)  # many exact z ties (quantised depth)
    a = subsample_points(c, 100)
    for _ in range(5):
        b = subsample_points(c[:, rng.permutation(300)], 100)
        np.testing.assert_array_equal(a, b)


def test_sortable_float_keys_keep_the_order():
    from services.predictor.networks import _sortable_u32

    v = np.array([-np.inf, -3.5, -1e-30, -0.0, 0.0, 1e-30, 2.0, 7.25, np.inf], np.float32)
    k = _sortable_u32(v)
    assert np.all(np.diff(k.astype(np.float64)) >= 0) and np.all(np.diff(k[[0, 1, 2, 5, 6, 7, 8]]) > 0)
    rng = np.random.default_rng(0)
    w = rng.normal(size=1000).astype(np.float32)
    np.testing.assert_array_equal(np.sort(w), w[np.argsort(_sortable_u32(w), kind="stable")])

"""Model construction: heads, grayscale initialisation, pretrained loading, named configs, jitter."""

import numpy as np
import pytest
import torch
import torchvision

from nvsaug.trainers.config import NAMED_CONFIGS, PoseTrainConfig, named_config
from nvsaug.trainers.data import PositionNormalizer, parse_dataset_arg, to_input_tensor
from nvsaug.trainers.models import LSTMReduction, PoseRegressor, build_backbone, first_conv, to_grayscale_input


@pytest.mark.parametrize("backbone", ["resnet18", "googlenet"])
def test_grayscale_first_conv_is_sum_of_rgb(backbone):
    torch.manual_seed(0)
    net, _ = build_backbone(backbone)
    w_rgb = first_conv(net, backbone).weight.detach().clone()
    conv_rgb = torch.nn.Conv2d(3, w_rgb.shape[0], first_conv(net, backbone).kernel_size,
                               first_conv(net, backbone).stride, first_conv(net, backbone).padding, bias=False)
    conv_rgb.weight.data.copy_(w_rgb)
    to_grayscale_input(net, backbone)
    conv_g = first_conv(net, backbone)
    assert conv_g.in_channels == 1 and conv_g.weight.shape[1] == 1
    torch.testing.assert_close(conv_g.weight.detach(), w_rgb.sum(dim=1, keepdim=True))
    # a gray image g gives the response the RGB conv gives to (g, g, g)
    g = torch.rand(2, 1, 40, 40)
    torch.testing.assert_close(conv_g(g), conv_rgb(g.expand(-1, 3, -1, -1)), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("arch", ["cnn", "lstm"])
def test_heads_shapes_and_split(arch):
    torch.manual_seed(0)
    conf = named_config("custom", arch=arch, backbone="resnet18", image_size=32, dropout=0.3)
    m = PoseRegressor(conf).eval()
    x = torch.randn(3, 3, 32, 32)
    z = m.encode(x)
    assert z.shape == (3, 1024 if arch == "lstm" else 2048)
    p, q = m(x)
    assert p.shape == (3, 3) and q.shape == (3, 4)
    # eval mode: forward == head(encode) deterministic; mc=True resamples
    torch.testing.assert_close(m.head(z)[0], p)
    assert not torch.allclose(m.head(z, mc=True)[0], m.head(z, mc=True)[0])


def test_lstm_reduction_reads_four_directions():
    torch.manual_seed(0)
    red = LSTMReduction(hidden=8)
    f = torch.randn(2, 2048)
    out = red(f)
    assert out.shape == (2, 32)
    # directions: blocks = [top→bottom, bottom→top, left→right, right→left]. The cell read *last* by an LSTM
    # dominates its final state: cell (0, 0) is last for the two reverse LSTMs, (31, 63) for the forward ones.
    def change(idx):
        g = f.clone()
        g[:, idx] += 5.0
        return (red(g) - out).abs().reshape(2, 4, 8).amax(dim=(0, 2)).detach()

    first, last = change(0), change(2047)
    assert first[1] > 1e-3 and first[3] > 1e-3 and first[1] > 100 * first[0]
    assert last[0] > 1e-3 and last[2] > 1e-3 and last[0] > 100 * last[1]


def test_gray_model_and_input():
    conf = named_config("C2", backbone="resnet18", image_size=32)  # the paper's grayscale config, CPU backbone
    m = PoseRegressor(conf).eval()
    img = (np.random.default_rng(0).random((2, 32, 32, 3)) * 255).astype(np.uint8)
    x = to_input_tensor(img, "gray")
    assert x.shape == (2, 1, 32, 32)
    p, q = m(x)
    assert p.shape == (2, 3)
    assert to_input_tensor(img, "rgb").shape == (2, 3, 32, 32)


def test_googlenet_builds_and_runs():
    conf = named_config("C1", image_size=64)
    assert conf.backbone == "googlenet" and conf.arch == "cnn" and conf.loss == "beta"
    m = PoseRegressor(conf).eval()
    p, q = m(torch.randn(2, 3, 64, 64))
    assert p.shape == (2, 3) and q.shape == (2, 4)


def test_pretrained_state_dict_is_loaded(tmp_path):
    torch.manual_seed(1)
    ref, _ = build_backbone("resnet18")
    sd = {k: v for k, v in ref.state_dict().items()}
    sd["fc.weight"] = torch.zeros(1000, 512)  # a classifier head that must be skipped
    torch.save(sd, tmp_path / "r18.pth")
    torch.manual_seed(2)
    m = PoseRegressor(named_config("custom", backbone="resnet18", pretrained=str(tmp_path / "r18.pth")))
    torch.testing.assert_close(m.backbone.conv1.weight, ref.conv1.weight)
    assert m.pretrained_info["loaded"] > 50 and "fc.weight" in m.pretrained_info["skipped"]
    # grayscale after loading: sum of the loaded RGB weights
    g = PoseRegressor(named_config("custom", backbone="resnet18", colour="gray", pretrained=str(tmp_path / "r18.pth")))
    torch.testing.assert_close(g.backbone.conv1.weight, ref.conv1.weight.sum(1, keepdim=True))
    with pytest.raises(ValueError, match="not found"):
        PoseRegressor(named_config("custom", backbone="resnet18", pretrained=str(tmp_path / "missing.pth")))
    torch.save({"foo": torch.zeros(3)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="no tensor matches"):
        PoseRegressor(named_config("custom", backbone="resnet18", pretrained=str(tmp_path / "bad.pth")))


#: the paper's table of configurations and its protocol's optimizer (SGD for C1–C3, Adam for C4–C6)
PAPER_TABLE = {
    "C1": ("cnn", "googlenet", "beta", "rgb", "sgd"),
    "C2": ("cnn", "googlenet", "d", "gray", "sgd"),
    "C3": ("cnn", "googlenet", "d", "rgb", "sgd"),
    "C4": ("cnn", "resnet50", "d", "rgb", "adam"),
    "C5": ("lstm", "googlenet", "d", "rgb", "adam"),
    "C6": ("lstm", "resnet50", "d", "rgb", "adam"),
}


@pytest.mark.parametrize("name", sorted(PAPER_TABLE))
def test_named_configs_build_the_papers_table(name):
    from nvsaug.trainers.losses import PoseLoss
    from nvsaug.trainers.train import make_optimizer

    arch, backbone, loss, colour, opt = PAPER_TABLE[name]
    conf = named_config(name, image_size=32)
    m = PoseRegressor(conf)
    # architecture: the LSTM reduction over the 2048 feature, or none
    assert isinstance(m.reduce, LSTMReduction) == (arch == "lstm")
    # backbone: the torchvision network, by class
    want = torchvision.models.GoogLeNet if backbone == "googlenet" else torchvision.models.ResNet
    assert isinstance(m.backbone, want)
    if backbone == "resnet50":
        assert len(m.backbone.layer3) == 6  # ResNet50's 3-4-6-3 blocks, not ResNet18's
    # colour: the first convolution takes 1 or 3 channels
    assert first_conv(m.backbone, conf.backbone).in_channels == (1 if colour == "gray" else 3)
    # loss: β-loss weighs the quaternion distance by β, the d-loss the angle by d
    lf = PoseLoss(conf.loss, conf.beta, conf.d)
    p = torch.zeros(1, 3)
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    q_hat = torch.tensor([[np.cos(0.05), np.sin(0.05), 0.0, 0.0]])  # 0.1 rad about x
    got = float(lf.per_sample(p, q, p, q_hat))
    expect = conf.d * 0.1 if loss == "d" else conf.beta * float(torch.linalg.norm(q - q_hat))
    assert got == pytest.approx(expect, rel=1e-4) and conf.loss == loss
    # optimizer of the protocol
    o = make_optimizer(conf, m.parameters())
    assert isinstance(o, torch.optim.SGD if opt == "sgd" else torch.optim.Adam)


def test_a_model_saved_under_the_old_ladder_is_not_reported_as_todays(tmp_path):
    from nvsaug.trainers.checkpoint import load_model, save_model
    from nvsaug.trainers.config import reconcile_name
    from nvsaug.trainers.data import PositionNormalizer

    # the pre-2026-12 C6: LSTM ResNet50 d-loss *gray*; stored with its fields, as train-pose wrote it
    old = named_config("custom", arch="lstm", backbone="resnet18", loss="d", colour="gray", image_size=32)
    old = PoseTrainConfig.from_dict({**old.to_dict(), "name": "C6"})
    norm = PositionNormalizer(np.zeros(3), np.ones(3))
    save_model(tmp_path / "model.pt", PoseRegressor(old), old, norm, 1, 0.5)
    model, conf, _ = load_model(tmp_path)
    assert conf.name == "legacy-C6" and conf.colour == "gray"        # its stored fields decide
    assert model.in_channels == 1
    new = named_config("C6", backbone="resnet18", image_size=32)     # a CPU variant keeps its name
    assert reconcile_name(new).name == "C6"


def test_named_configs_and_overrides():
    assert sorted(NAMED_CONFIGS) == ["C1", "C2", "C3", "C4", "C5", "C6"]
    combos = {(c["arch"], c["backbone"], c["loss"], c["colour"]) for c in NAMED_CONFIGS.values()}
    assert len(combos) == 6
    c6 = named_config("c6", backbone="resnet18", d=1.0, epochs=None)
    assert (c6.name, c6.arch, c6.loss, c6.colour, c6.backbone, c6.d) == ("C6", "lstm", "d", "rgb", "resnet18", 1.0)
    assert named_config("C1").lr == 1e-2 and named_config("C6").lr == 1e-4         # lr by optimizer
    assert named_config("C1", optimizer="adam").lr == 1e-4 and named_config("C1", lr=0.5).lr == 0.5
    assert c6.epochs == PoseTrainConfig().epochs
    assert PoseTrainConfig.from_dict(c6.to_dict()) == c6
    with pytest.raises(ValueError, match="unknown config"):
        named_config("C7")
    with pytest.raises(ValueError, match="backbone"):
        named_config("C1", backbone="vgg")
    with pytest.raises(ValueError, match="unknown config field"):
        PoseTrainConfig.from_dict({"colur": "rgb"})


def test_position_normalizer_and_dataset_args():
    p = np.array([[0.0, 10.0, -2.0], [4.0, 12.0, -2.0], [2.0, 11.0, -2.0]])
    n = PositionNormalizer.fit(p)
    pn = n.normalize(p)
    assert pn[:, :2].min() == pytest.approx(-1) and pn[:, :2].max() == pytest.approx(1)
    assert n.half[2] == pytest.approx(0.1)  # flat axis: floor 5 % of the largest half-range
    np.testing.assert_allclose(n.denormalize(pn), p)
    np.testing.assert_allclose(PositionNormalizer.from_dict(n.to_dict()).center, n.center)
    assert parse_dataset_arg("/a/b:val") == (parse_dataset_arg("/a/b")[0], "val")
    assert parse_dataset_arg("/a/b:c")[1] is None


def test_color_jitter_changes_colour_and_is_seeded():
    from nvsaug.augment.jitter import JitterConfig, color_jitter

    img = torch.rand(3, 16, 16)
    jit = color_jitter()
    torch.manual_seed(3)
    a = jit(img)
    torch.manual_seed(3)
    b = jit(img)
    torch.testing.assert_close(a, b)
    assert (a - img).abs().mean() > 1e-3
    assert torch.equal(color_jitter(JitterConfig(0, 0, 0, 0))(img), img)
    with pytest.raises(ValueError, match="hue"):
        color_jitter(JitterConfig(hue=0.7))

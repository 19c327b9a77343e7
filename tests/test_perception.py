"""The auto-perceptive network (eq. 9-11): shapes and losses, config refusals, conditioning, decoder.

The learning tests share one small seeded dataset of real renders (64×64, goal re-placed per frame)
and two short trainings (ω = 1 and ω = 0) of a small network, module-scoped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from april.config import ConfigError, EnvConfig, PerceptionConfig, load_config
from april.envs import make
from april.envs.dataset import collect_random
from april.metrics import PERC_ERR_PREFIX, PERC_LOSS_COND, PERC_LOSS_RECON, MemorySink, Progress
from april.perception import (
    ARTIFACT_MODEL,
    ARTIFACT_RECONSTRUCTIONS,
    AutoEncoder,
    PerceptionModel,
    probe_r2,
    to_tensor,
    train_perception,
    vp_losses,
)

SMALL = {"channels": (8, 16, 16, 32), "hidden": 64}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


CASES = [(6, 6, 1.0), (6, 6, 0.5), (8, 6, 1.0), (6, 0, 0.0), (16, 0, 0.0), (4, 3, 2.0), (6, 6, 0.0)]


@pytest.mark.parametrize(("n", "m", "omega"), CASES)
def test_shapes_and_losses(n: int, m: int, omega: float) -> None:
    cfg = PerceptionConfig(n=n, m=m, omega=omega, **SMALL)
    net = AutoEncoder(cfg, 32)
    x = torch.rand(5, 3, 32, 32)
    s = torch.randn(5, 6)
    z, x_hat = net(x)
    assert z.shape == (5, n) and x_hat.shape == (5, 3, 32, 32)
    assert float(x_hat.detach().min()) >= 0.0 and float(x_hat.detach().max()) <= 1.0
    loss, l_r, l_c = vp_losses(x, x_hat, z, s, m, omega)
    # eq. (9)-(11) against a plain reference
    ref_r = np.abs(x.numpy() - x_hat.detach().numpy()).mean()
    ref_c = np.abs(z.detach().numpy()[:, :m] - s.numpy()[:, :m]).mean() if m else 0.0
    assert float(l_r) == pytest.approx(ref_r, rel=1e-5)
    assert float(l_c) == pytest.approx(ref_c, rel=1e-5, abs=1e-7)
    assert float(loss) == pytest.approx(ref_r + omega * ref_c, rel=1e-5)
    loss.backward()
    assert all(p.grad is not None for p in net.parameters())


@pytest.mark.parametrize(("n", "m"), [(8, 6), (9, 6)])
def test_free_keypoints_are_the_free_dims(n: int, m: int) -> None:
    """perception.free_keypoints (issue 33): the n − m free dims are soft-argmax image coordinates
    (times FREE_KEYPOINT_SCALE, so within ±it) of learnt maps, which the loss trains; the first m
    stay the head's. Only beside semantic dims (0 < m < n): m = 0 and m = n keep the head alone."""
    from april.perception import FREE_KEYPOINT_SCALE

    for plain in ((16, 0), (6, 6)):
        net = AutoEncoder(PerceptionConfig(n=plain[0], m=plain[1], free_keypoints=True, **SMALL), 32)
        assert net.free == 0 and net.enc_head[-1].out_features == plain[0]

    cfg = PerceptionConfig(n=n, m=m, omega=1.0, free_keypoints=True, **SMALL)
    net = AutoEncoder(cfg, 32)
    assert net.enc_head[-1].out_features == m
    z, x_hat = net(torch.rand(4, 3, 32, 32))
    assert z.shape == (4, n) and float(z[:, m:].abs().max()) <= FREE_KEYPOINT_SCALE
    loss, _, _ = vp_losses(torch.rand(4, 3, 32, 32), x_hat, z, torch.randn(4, 6), m, 1.0)
    loss.backward()
    assert float(net.free_maps.weight.grad.abs().sum()) > 0


def test_the_box_recipe_reaches_an_unconditioned_latent_only_when_asked() -> None:
    """perception.unconditioned_box: with m = 0 every dim is a keypoint and the box pixels weigh
    1 + box_weight; without it (the default) an m = 0 latent is the plain auto-encoder, and m = n
    never gets the recipe (no free dim)."""
    from april.perception import box_weight

    for flag in (False, True):
        cfg = PerceptionConfig(n=6, m=0, omega=0.0, unconditioned_box=flag, box_weight=100.0, **SMALL)
        net = AutoEncoder(cfg, 32)
        assert net.free == (6 if flag else 0) and net.enc_head[-1].out_features == (0 if flag else 6)
        assert box_weight(cfg) == (100.0 if flag else 0.0)
        full = PerceptionConfig(n=6, m=6, omega=1.0, unconditioned_box=flag, box_weight=100.0, **SMALL)
        assert AutoEncoder(full, 32).free == 0 and box_weight(full) == 0.0
    z, _ = AutoEncoder(PerceptionConfig(n=6, m=0, omega=0.0, unconditioned_box=True, **SMALL), 32)(
        torch.rand(2, 3, 32, 32)
    )
    assert z.shape == (2, 6)


def test_a_keypoint_follows_a_spot_linearly() -> None:
    """What makes a keypoint dim a position: the soft-argmax of a map that fires on a spot sits at
    the spot, so a spot moved by equal steps moves the dim by equal steps."""
    from april.perception import SpatialSoftArgmax

    kp = SpatialSoftArgmax(1)
    xs = []
    for col in (2, 6, 10):
        feat = torch.zeros(1, 1, 16, 16)
        feat[0, 0, 7:9, col : col + 2] = 20.0
        xs.append(kp(feat).detach().numpy()[0])
    (x0, y0), (x1, y1), (x2, y2) = xs
    assert x0 < x1 < x2 and x2 - x1 == pytest.approx(x1 - x0, rel=1e-3)
    assert y0 == pytest.approx(y1, abs=1e-3) == pytest.approx(y2, abs=1e-3)


def test_bce_reconstruction_loss() -> None:
    """perception.recon_loss = bce: L_r is the mean per-pixel cross-entropy, lowest at ô = o."""
    x = torch.tensor([[0.0, 1.0], [0.25, 0.9]]).reshape(1, 1, 2, 2).expand(2, 3, 2, 2).contiguous()
    x_hat = torch.full_like(x, 0.5)
    z, s = torch.zeros(2, 6), torch.zeros(2, 6)
    _, l_r, _ = vp_losses(x, x_hat, z, s, 6, 1.0, "bce")
    assert float(l_r) == pytest.approx(np.log(2.0), rel=1e-5)  # −[x log ½ + (1 − x) log ½]
    guess = x * 0.8 + 0.1
    _, l_r2, _ = vp_losses(x, guess, z, s, 6, 1.0, "bce")
    xo, xh = x.numpy(), guess.numpy()
    assert float(l_r2) == pytest.approx(-(xo * np.log(xh) + (1 - xo) * np.log(1 - xh)).mean(), rel=1e-5)
    # ô = o (clamped) beats any other guess, pixel for pixel
    _, best, _ = vp_losses(x, x, z, s, 6, 1.0, "bce")
    assert float(best) < float(l_r2) < float(l_r)
    with pytest.raises(ValueError, match=r"perception\.recon_loss: unknown loss 'l2'"):
        vp_losses(x, x_hat, z, s, 6, 1.0, "l2")
    with pytest.raises(ConfigError, match=r"perception\.recon_loss: .*'l1' or 'bce'"):
        load_config(overrides={"perception.recon_loss": "mse"})


@pytest.mark.parametrize(
    "flags", [{"coord_channels": False}, {"spatial_softmax": False}, {"group_norm": True}]
)
def test_architecture_options(flags: dict) -> None:
    net = AutoEncoder(PerceptionConfig(**SMALL, **flags), 32)
    z, x_hat = net(torch.rand(2, 3, 32, 32))
    assert z.shape == (2, 6) and x_hat.shape == (2, 3, 32, 32)


def test_bad_config_refused_with_field_messages() -> None:
    with pytest.raises(ConfigError, match=r"perception\.m: m \(5\) must not exceed n \(4\)"):
        load_config(overrides={"perception.n": 4, "perception.m": 5})
    with pytest.raises(ConfigError, match=r"perception\.m: .*less than or equal to 6"):  # s̄ has 6 dims
        load_config(overrides={"perception.n": 16, "perception.m": 8})
    with pytest.raises(ConfigError, match=r"perception\.omega: .*greater than or equal to 0"):
        load_config(overrides={"perception.omega": -0.5})
    with pytest.raises(ValueError, match=r"env\.image_size \(40\) must be divisible"):
        AutoEncoder(PerceptionConfig(**SMALL), 40)
    with pytest.raises(ConfigError, match=r"perception\.kernel: must be odd"):
        load_config(overrides={"perception.kernel": 4})
    with pytest.raises(ConfigError, match=r"env\.image_size: env\.image_size \(40\) must be divisible"):
        load_config(overrides={"input": "perceived", "env.image_size": 40})


# --- learning tests on real renders ---------------------------------------------------------------


@pytest.fixture(scope="module")
def data() -> dict:
    torch.set_num_threads(1)
    ds = collect_random(EnvConfig(max_steps=20), episodes=14, seed=3, goal_resamples=1)
    frames, states = ds.perception_frames()
    groups = np.concatenate([ds.episode, ds.episode])  # one resample per step, in step order
    return {"frames": frames, "states": states, "groups": groups}


@pytest.fixture(scope="module")
def trained(data: dict, tmp_path_factory: pytest.TempPathFactory) -> dict:
    torch.set_num_threads(1)
    out = {}
    for omega in (1.0, 0.0):
        cfg = PerceptionConfig(
            n=6, m=6 if omega else 0, omega=omega, epochs=20, batch_size=32, val_fraction=0.25, **SMALL
        )
        sink = MemorySink()
        model, report = train_perception(
            data["frames"],
            data["states"],
            cfg,
            sink,
            seed=0,
            groups=data["groups"],
            out_dir=tmp_path_factory.mktemp(f"omega{omega}"),
        )
        out[omega] = (model, report, sink)
    return out


def _val(data: dict, report: dict) -> tuple[np.ndarray, np.ndarray]:
    mask = np.isin(data["groups"], report["val_groups"])
    return data["frames"][mask], data["states"][mask]


def test_conditioning_correlates_with_state(data: dict, trained: dict) -> None:
    """ω > 0: perceived dims track s̄ on held-out episodes; ω = 0: the same dims do not."""
    corr = {}
    for omega, (model, report, _) in trained.items():
        frames, states = _val(data, report)
        assert len(frames) > 50
        z = model.encode(frames)
        corr[omega] = np.array([abs(np.corrcoef(z[:, i], states[:, i])[0, 1]) for i in range(6)])
    # A short training on 14 short episodes: the held-out range is small, so the bar is modest;
    # a model that ignores L_c scores like the ω = 0 one (≈ 0.3 here).
    assert corr[1.0].mean() > 0.6, corr
    assert corr[1.0].mean() > corr[0.0].mean() + 0.25, corr


def test_reports_losses_errors_and_artifacts(trained: dict) -> None:
    model, report, sink = trained[1.0]
    assert (
        sink.last(PERC_LOSS_RECON) < sink.metrics[[k for k, _, _ in sink.metrics].index(PERC_LOSS_RECON)][1]
    )
    assert sink.last(PERC_LOSS_COND) == pytest.approx(report["loss_cond"])
    for name in ("x", "y", "z", "gx", "gy", "gz"):
        assert 0.0 < sink.last(PERC_ERR_PREFIX + name) == report["err_m"][name]
    assert max(report["err_m"][k] for k in ("x", "y", "z")) < 0.05  # gripper within 5 cm
    assert set(sink.artifacts) == {ARTIFACT_MODEL, ARTIFACT_RECONSTRUCTIONS}
    png = sink.artifacts[ARTIFACT_RECONSTRUCTIONS].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    _, report0, _ = trained[0.0]
    assert "err_m" not in report0 or report0["err_m"] == {}


def test_bce_training_learns_and_reports_its_own_loss(data: dict, trained: dict, tmp_path: Path) -> None:
    """perception.recon_loss = bce end to end: the held-out L_r reported is the BCE, and a model
    trained on it beats the L1-trained one (same data, net, seed, epochs) at BCE, and loses at L1."""
    torch.set_num_threads(1)
    cfg = PerceptionConfig(
        n=6, m=6, omega=1.0, epochs=20, batch_size=32, val_fraction=0.25, recon_loss="bce", **SMALL
    )
    sink = MemorySink()
    model, report = train_perception(
        data["frames"], data["states"], cfg, sink, seed=0, groups=data["groups"], out_dir=tmp_path
    )
    recon = [v for k, v, _ in sink.metrics if k == PERC_LOSS_RECON]
    assert recon[-1] < recon[0], recon
    assert max(report["err_m"][k] for k in ("x", "y", "z")) < 0.05  # gripper within 5 cm, as with L1
    frames, _ = _val(data, report)
    x, zeros = to_tensor(frames), torch.zeros(len(frames), 6)

    def losses(m: PerceptionModel) -> dict[str, float]:
        with torch.no_grad():
            z, x_hat = m.net(x)  # the decoder's own output
        return {loss: float(vp_losses(x, x_hat, z, zeros, 6, 1.0, loss)[1]) for loss in ("bce", "l1")}

    mine, l1_model = losses(model), losses(trained[1.0][0])
    assert mine["bce"] == pytest.approx(report["val_loss_recon"], rel=1e-3)
    assert mine["bce"] < l1_model["bce"] and l1_model["l1"] < mine["l1"], (mine, l1_model)


def test_model_api_round_trip(data: dict, trained: dict) -> None:
    model, _, sink = trained[1.0]
    frames = data["frames"][:7]
    z = model.encode(frames)
    assert z.shape == (7, 6)
    # metres: the perceived gripper lies near the true one
    assert np.abs(z[:, :3] - data["states"][:7, :3]).mean() < 0.05
    imgs = model.decode(z)
    assert imgs.shape == (7, 64, 64, 3) and imgs.dtype == np.uint8
    assert model.semantic_range.shape == (6, 2) and np.all(
        model.semantic_range[:, 0] < model.semantic_range[:, 1]
    )
    assert model.latent_mean.shape == (6,) and np.all(model.latent_std > 0)
    loaded = PerceptionModel.load(sink.artifacts[ARTIFACT_MODEL])
    np.testing.assert_allclose(loaded.encode(frames), z, atol=1e-5)
    np.testing.assert_array_equal(loaded.decode(z), imgs)
    with pytest.raises(ValueError, match=r"decode: latents must be \(B, 6\)"):
        model.decode(np.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"encode: images must be"):
        model.encode(np.zeros((2, 32, 32, 3), np.uint8))


def _blue_centroid(img: np.ndarray) -> np.ndarray:
    """(row, col) centroid of the arm's blue links (the only blue in the `reach` scene)."""
    f = img.astype(np.float64)
    w = np.clip(f[..., 2] - 0.5 * (f[..., 0] + f[..., 1]), 0, None) ** 2
    rows, cols = np.mgrid[: img.shape[0], : img.shape[1]]
    return np.array([(w * rows).sum(), (w * cols).sum()]) / max(w.sum(), 1e-9)


def test_decoder_moves_the_arm_in_the_expected_direction(trained: dict) -> None:
    """Driving the semantic z (then x) dim moves the decoded arm as the real arm moves in renders."""
    model, _, _ = trained[1.0]
    env = make("reach")
    try:
        obs, _ = env.reset(seed=11)
        goal = env.goal
        renders, grips = {}, {}
        for axis in (2, 0):
            for sign in (-1, 1):
                env.reset(seed=11)
                for _ in range(3):  # ~ 8-12 cm along the axis
                    a = np.zeros(3)
                    a[axis] = 0.7 * sign
                    obs, *_ = env.step(a)
                renders[axis, sign], grips[axis, sign] = obs["image"], obs["state"][:3]
    finally:
        env.close()
    for axis in (2, 0):
        real = _blue_centroid(renders[axis, 1]) - _blue_centroid(renders[axis, -1])
        lat = {s: np.concatenate([grips[axis, s], goal]) for s in (-1, 1)}
        dec = _blue_centroid(model.decode(lat[1])) - _blue_centroid(model.decode(lat[-1]))
        assert np.linalg.norm(real) > 1.0, (axis, real)  # the real arm moves visibly
        cos = float(real @ dec / (np.linalg.norm(real) * np.linalg.norm(dec) + 1e-9))
        assert cos > 0.7, (axis, real, dec)
        assert np.linalg.norm(dec) > 0.4 * np.linalg.norm(real), (axis, real, dec)


def test_probe_r2_finds_what_features_hold_and_nothing_else() -> None:
    """The box probe of `april bench perception`: leave-one-out R² of a linear probe."""
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(200, 4))
    held = feats @ rng.normal(size=(4, 2)) + 0.3  # affine in the features
    noise = rng.normal(size=(200, 1))  # unrelated
    r2 = probe_r2(feats, np.c_[held, noise])
    assert r2[0] > 0.999 and r2[1] > 0.999 and r2[2] < 0.05
    # the closed form equals refitting without each sample in turn
    x, y = np.c_[feats[:30], np.ones(30)], noise[:30, 0]
    loo = []
    for i in range(30):
        keep = np.arange(30) != i
        w, *_ = np.linalg.lstsq(x[keep], y[keep], rcond=None)
        loo.append(y[i] - x[i] @ w)
    expected = 1 - np.sum(np.square(loo)) / np.sum((y - y.mean()) ** 2)
    assert probe_r2(feats[:30], noise[:30, 0]) == pytest.approx([expected])
    with pytest.raises(ValueError, match="probe_r2: 5 samples"):
        probe_r2(feats[:5], noise[:5])


def test_hidden_goal_split_counts_each_side() -> None:
    """`april bench perception` goal_first_frame: errors split by a visible goal pixel."""
    from april.bench.perception import hidden_goal_split

    err = np.array([0.01, 0.02, 0.09, 0.12, 0.03, 0.07])
    px = np.array([9, 12, 0, 0, 0, 4])
    g = hidden_goal_split(err, px, 0.05)
    assert g["hidden_fraction"] == pytest.approx(0.5)
    assert g["err_visible_m"] == pytest.approx((0.01 + 0.02 + 0.07) / 3)
    assert g["err_hidden_m"] == pytest.approx((0.09 + 0.12 + 0.03) / 3)
    assert (g["off_visible"], g["off_hidden"]) == (pytest.approx(1 / 3), pytest.approx(2 / 3))
    assert g["off_that_are_hidden"] == pytest.approx(2 / 3)  # 0.09, 0.12 of 0.09, 0.12, 0.07
    assert np.isnan(hidden_goal_split(err[:2], px[:2], 0.05)["err_hidden_m"])
    with pytest.raises(ValueError, match="hidden_goal_split: \\(6,\\) errors against \\(5,\\)"):
        hidden_goal_split(err, px[:5], 0.05)


def test_weights_on_the_decoder_only_leave_the_encoder_as_the_plain_loss_trains_it() -> None:
    """``perception.weights_decoder_only``: the weighted L_r (issue 26) trains the decoder alone; the
    encoder gets exactly the gradient of eq. 9's plain mean (and L_c), the decoder exactly the
    gradient it gets when the weights reach both."""
    from april.perception import step_loss

    torch.manual_seed(0)
    x = torch.rand(8, 3, 32, 32)
    x[:, 0, 10:14, 10:14], x[:, 1:, 10:14, 10:14] = 0.9, 0.1  # a red goal sphere in every frame
    s = torch.randn(8, 6)
    base = PerceptionConfig(n=6, m=6, channels=(8, 16), hidden=16)
    weights = {"recon_weight": 10.0, "goal_weight": 200.0}
    net = AutoEncoder(base, 32)

    def grads(**kw: object) -> dict[str, torch.Tensor]:
        net.zero_grad(set_to_none=True)
        step_loss(net, x, s, base.model_copy(update=kw))[0].backward()
        return {k: p.grad.clone() for k, p in net.named_parameters() if p.grad is not None}

    plain, both, dec_only = grads(), grads(**weights), grads(**weights, weights_decoder_only=True)
    encoder = [k for k in plain if k.startswith(("enc_", "keypoints"))]
    decoder = [k for k in plain if k.startswith(("dec_fc", "dec_up"))]
    assert encoder and decoder and set(dec_only) == set(plain)
    for k in encoder:
        assert torch.allclose(dec_only[k], plain[k], atol=1e-7), k
    for k in decoder:
        assert torch.allclose(dec_only[k], both[k], atol=1e-7), k
    assert any(not torch.allclose(both[k], plain[k], atol=1e-6) for k in encoder)  # the weights matter
    assert all(p.requires_grad for p in net.parameters())  # the decoder is trainable again after


def test_the_drawing_decoder_leaves_the_fit_as_it_was_and_survives_a_save(tmp_path: Path) -> None:
    """``perception.draw_epochs`` (issue 26): the encoder, the fit's own decoder, the
    latent statistics and torch's global generator come out of a fit with a drawing decoder exactly as
    without one (so the policy a run trains is the same); decoding uses the drawing decoder unless told
    ``drawn=False``, and a saved model keeps it; a file from before it loads with none."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(48, 32, 32, 3), dtype=np.uint8)
    states = rng.normal(size=(48, 6))
    fits = {}
    for name, extra in (("plain", {"draw_epochs": 0}), ("d2", {"draw_epochs": 2})):
        cfg = PerceptionConfig(n=6, m=6, epochs=2, batch_size=16, val_fraction=0.0, **SMALL, **extra)
        model, report = train_perception(frames, states, cfg, seed=4, out_dir=tmp_path / name)
        fits[name] = (model, report, torch.rand(3))  # the next draw from the global generator
    (plain, plain_report, plain_next), (drawn, drawn_report, drawn_next) = fits["plain"], fits["d2"]
    assert plain.drawer is None and drawn.drawer is not None
    assert (plain_report["draw_epochs"], drawn_report["draw_epochs"]) == (0, 2) and drawn_report["draw_s"] > 0
    for k, v in plain.net.state_dict().items():
        assert torch.equal(v, drawn.net.state_dict()[k]), k
    assert torch.equal(plain_next, drawn_next)
    np.testing.assert_array_equal(plain.latent_mean, drawn.latent_mean)
    z = drawn.encode(frames[:5])
    np.testing.assert_array_equal(z, plain.encode(frames[:5]))
    np.testing.assert_array_equal(drawn.decode(z, drawn=False), plain.decode(z))
    assert not np.array_equal(drawn.decode(z), plain.decode(z))  # the drawing decoder learnt
    decoder_keys = {k for k in drawn.drawer.state_dict() if k.startswith(("dec_fc", "dec_up"))}
    assert decoder_keys and all(  # it changed the decoder only
        torch.equal(v, drawn.net.state_dict()[k])
        for k, v in drawn.drawer.state_dict().items()
        if k not in decoder_keys
    )
    loaded = PerceptionModel.load(tmp_path / "d2" / ARTIFACT_MODEL)
    np.testing.assert_array_equal(loaded.decode(z), drawn.decode(z))
    np.testing.assert_array_equal(loaded.decode(z, drawn=False), plain.decode(z))
    old = torch.load(tmp_path / "d2" / ARTIFACT_MODEL, weights_only=True)
    del old["draw_state_dict"]
    torch.save(old, tmp_path / "old.pt")
    assert PerceptionModel.load(tmp_path / "old.pt").drawer is None


def test_the_fit_reports_its_progress_within_each_epoch(data: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 36.2: the bar stood still through 6-8 s epochs (one report an epoch). The fit reports
    at most every PROGRESS_EVERY_S within an epoch too; at 0 s it reports every batch, so each
    epoch's reports are forward, name their batch, and fall strictly between its end-of-epoch ones."""
    from april import perception

    monkeypatch.setattr(perception, "PROGRESS_EVERY_S", 0.0)
    torch.set_num_threads(1)
    cfg = PerceptionConfig(
        n=6, m=6, omega=1.0, epochs=2, batch_size=32, val_fraction=0.25, draw_epochs=0, **SMALL
    )
    sink = MemorySink()
    said = Progress(sink).of("fit_perception")  # as a run hears it (its fit's share of the bar)
    train_perception(data["frames"], data["states"], cfg, sink, seed=0, groups=data["groups"], progress=said)
    fit = [(f, msg) for phase, f, msg in sink.phases if phase == "fit_perception"]
    fractions = [f for f, _ in fit]
    assert fractions == sorted(fractions), fit
    ends = [f for f, msg in fit if "L_r" in msg]  # the end-of-epoch reports
    assert len(ends) == 2, fit
    within = [(f, msg) for f, msg in fit if ", batch " in msg]
    first = [f for f, msg in within if msg.startswith("epoch 1/2")]
    second = [f for f, msg in within if msg.startswith("epoch 2/2")]
    assert len(first) >= 3 and len(second) >= 3, fit
    # batch 1 of an epoch starts where the last epoch ended
    assert max(first) < ends[0] <= min(second) < max(second) < ends[1], fit
    assert len(set(first)) == len(first), "a report within the epoch that did not move the bar"

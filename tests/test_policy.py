"""Tests of policy/: encoder, augmentation, diffusion, model, checkpoints, training, controller.

Everything runs on CPU in tens of seconds: learnability is shown on toys (a head-only
diffusion problem on fixed features; a tiny encoder on images where a drawn square's
position encodes Δp), not on the real workcell data.
"""
from __future__ import annotations

import json
import math
import struct
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import Dataset

from policy.augment import AugmentConfig, augment
from policy.checkpoint import (CheckpointError, load_checkpoint, read_meta, read_train_state, save_checkpoint,
                               sidecar_path, state_dir)
from policy.controller import (PHASE_COARSE, PHASE_CONTACT, PHASE_FINE, C2FParams, c2f_overrides, c2f_step,
                               direct_step, oracle_delta, reversal_gain)
from policy.diffusion import NoiseSchedule, squared_cosine_betas
from policy.model import DeltaPolicy, DiffusionHead, PolicyConfig, compute_delta_stats
from policy.resnet import RESNET18_TRUNK_PARAMS, ResNet18GN, count_params, gn_groups, load_imagenet_safetensors
from policy.train import StepBatchSampler, TrainConfig, split_indices, train, validate
from sim.pose import ominus, oplus

torch.set_num_threads(min(2, torch.get_num_threads()))


# ------------------------------------------------------------------ toy data
class Squares(Dataset):
    """View 0 shows a bright square whose position encodes (Δx, Δy), view 1 one for (Δz, Δψ)."""

    SCALE = np.array([0.05, 0.05, 0.05, 0.5], np.float32)  # m, m, m, rad

    def __init__(self, n: int, size: int = 32, seed: int = 0):
        self.u = np.random.default_rng(seed).uniform(-1, 1, (n, 4)).astype(np.float32)
        self.size = size

    def __len__(self):
        return len(self.u)

    def all_delta_p(self):
        return self.u * self.SCALE

    def __getitem__(self, i):
        S, k, u = self.size, 6, self.u[i]
        img = np.full((2, 3, S, S), 30, np.uint8)
        for v in range(2):
            cx = int(round((u[2 * v] + 1) / 2 * (S - k)))
            cy = int(round((u[2 * v + 1] + 1) / 2 * (S - k)))
            img[v, :, cy:cy + k, cx:cx + k] = np.array([220, 200, 180], np.uint8).reshape(3, 1, 1)
        return {"images": torch.from_numpy(img), "delta_p": torch.from_numpy(u * self.SCALE),
                "contact": False, "kind": "wiggle" if i % 3 == 0 else "sweep"}


def tiny_cfg(head: str = "diffusion", **kw) -> PolicyConfig:
    base = dict(head=head, width=8, image_size=32, cond_dim=64, hidden=64, n_blocks=2, time_dim=32,
                n_samples=4, augment=AugmentConfig(enabled=False))
    base.update(kw)
    return PolicyConfig(**base)


def tiny_train_cfg(**kw) -> TrainConfig:
    base = dict(steps=6, batch=16, lr=2e-3, warmup=2, val_every=0, ckpt_every=0, log_every=1,
                show_progress=False, ema_decay=0.99, val_fraction=0.1, val_block=16, device="cpu")
    base.update(kw)
    return TrainConfig(**base)


def normed_policy(cfg: PolicyConfig, seed: int = 0) -> DeltaPolicy:
    torch.manual_seed(seed)
    m = DeltaPolicy(cfg)
    m.set_normalization(compute_delta_stats(Squares(64).all_delta_p()))
    return m


# ------------------------------------------------------------------ resnet
def test_resnet18_gn_shapes_and_param_count():
    m = ResNet18GN(width=64)
    assert count_params(m) == RESNET18_TRUNK_PARAMS == 11_176_512
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in m.modules())
    assert any(isinstance(x, torch.nn.GroupNorm) for x in m.modules())
    with torch.no_grad():
        assert m(torch.rand(2, 3, 96, 96)).shape == (2, 512)
        small = ResNet18GN(width=16)
        assert small(torch.rand(1, 3, 128, 128)).shape == (1, 128)
        assert small(torch.rand(1, 3, 224, 224)).shape == (1, 128)
    for c in (8, 24, 40, 56, 64, 512):
        g = gn_groups(c)
        assert c % g == 0 and g >= 1


def test_spatial_pool_keeps_where_the_features_are():
    """pool="spatial" flattens the 3 x 3 stride-32 map at 96 px; unlike the global average
    it tells apart two images whose content differs only by where it sits."""
    torch.manual_seed(0)
    m = ResNet18GN(width=8, pool="spatial", image_size=96, zero_init_residual=False).eval()
    assert m.out_dim == 8 * 8 * 9
    x = torch.zeros(1, 3, 96, 96)
    x[..., 0:32, 0:32] = 1.0
    y = torch.flip(x, dims=(-1,))
    with torch.no_grad():
        fx, fy = m(x), m(y)
    assert fx.shape == (1, 8 * 8 * 9)
    assert not torch.allclose(fx, fy, atol=1e-4)
    with pytest.raises(ValueError, match="pool"):
        ResNet18GN(width=8, pool="max")
    pol = DeltaPolicy(PolicyConfig(width=8, pool="spatial"))
    assert pol.cfg.architecture()["pool"] == "spatial"
    with pytest.raises(ValueError, match="pool"):
        PolicyConfig(pool="softmax")


def test_imagenet_loader_transfers_convs_only(tmp_path):
    src = ResNet18GN(width=64)
    # Forge a torchvision-format file: BN keys with running stats, an fc layer, a prefix.
    tv = {}
    for k, v in src.state_dict().items():
        k2 = k.replace("gn1", "bn1").replace("gn2", "bn2")
        tv["module." + k2] = torch.randn_like(v)
        if k2.endswith("bn1.weight") or k2.endswith("bn2.weight") or k2.endswith("downsample.1.weight"):
            tv["module." + k2.replace("weight", "running_mean")] = torch.zeros_like(v)
    tv["module.fc.weight"] = torch.randn(1000, 512)
    f = tmp_path / "r18.safetensors"
    save_file(tv, str(f))
    dst = ResNet18GN(width=64)
    gn_before = dst.gn1.weight.clone()
    rep = load_imagenet_safetensors(dst, f)
    assert len(rep["loaded"]) == 20  # 1 stem + 16 block convs + 3 downsample convs
    assert torch.equal(dst.layer3[0].conv2.weight, tv["module.layer3.0.conv2.weight"])
    assert torch.equal(dst.layer2[0].downsample[0].weight, tv["module.layer2.0.downsample.0.weight"])
    assert torch.equal(dst.gn1.weight, gn_before)  # norms keep identity affine by default
    assert "module.fc.weight".replace("module.", "") in rep["skipped"]
    rep2 = load_imagenet_safetensors(dst, f, copy_norm_affine=True)
    assert torch.equal(dst.gn1.weight, tv["module.bn1.weight"]) and len(rep2["loaded"]) > 20
    with pytest.raises(ValueError, match="width=64"):
        load_imagenet_safetensors(ResNet18GN(width=32), f)
    with pytest.raises(FileNotFoundError):
        load_imagenet_safetensors(dst, tmp_path / "nope.safetensors")


# ------------------------------------------------------------------ augmentation
def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_augment_shape_dtype_changes_pixels_and_views_independent():
    x = torch.randint(0, 256, (4, 1, 3, 40, 40), dtype=torch.uint8).repeat(1, 2, 1, 1, 1)  # identical views
    y = augment(x, AugmentConfig(), _gen())
    assert y.shape == x.shape and y.dtype == torch.float32
    assert 0.0 <= float(y.min()) and float(y.max()) <= 1.0
    assert (y - x.float() / 255).abs().mean() > 0.02
    assert (y[:, 0] - y[:, 1]).abs().mean() > 0.01  # the two views drew different parameters
    assert torch.equal(y, augment(x, AugmentConfig(), _gen()))  # reproducible with the generator
    off = augment(x, AugmentConfig(enabled=False), _gen())
    assert torch.equal(off, x.float() / 255)


def test_augment_no_colour_ablation_only_shifts():
    # A constant-colour image is invariant to a replicate-padded shift, so with color=False
    # the output equals the input; with colour on it must change.
    x = torch.zeros(3, 2, 3, 24, 24, dtype=torch.uint8)
    x[:, :, 0], x[:, :, 1], x[:, :, 2] = 200, 90, 30
    assert torch.allclose(augment(x, AugmentConfig(color=False), _gen()), x.float() / 255)
    assert not torch.allclose(augment(x, AugmentConfig(), _gen()), x.float() / 255)
    # A structured image is moved by the shift.
    z = torch.rand(8, 3, 24, 24)
    assert not torch.equal(augment(z, AugmentConfig(color=False, shift_px=3), _gen()), z)


def test_colour_ops_have_their_invariants():
    g = torch.linspace(0.3, 0.7, 16 * 16).view(1, 1, 16, 16).expand(6, 3, 16, 16).contiguous()  # grey ramp
    c = torch.rand(6, 3, 16, 16) * 0.16 + 0.42  # colourful but mid-range: nothing clamps
    luma = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    only = dict(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, grayscale_p=0.0, shift_px=0)
    # saturation and hue leave grey pixels grey and unchanged
    for k in ("saturation", "hue"):
        cfg = AugmentConfig(**{**only, k: 0.5 if k == "saturation" else 0.3})
        assert torch.allclose(augment(g, cfg, _gen()), g, atol=1e-5)
        assert not torch.allclose(augment(c, cfg, _gen()), c, atol=1e-3)
    # hue rotation keeps luma; contrast keeps mean luma; brightness scales all channels equally
    yh = augment(c, AugmentConfig(**{**only, "hue": 0.3}), _gen())
    assert torch.allclose((yh * luma).sum(1), (c * luma).sum(1), atol=1e-4)
    yc = augment(c, AugmentConfig(**{**only, "contrast": 0.3}), _gen())
    assert torch.allclose((yc * luma).sum(1).mean((1, 2)), (c * luma).sum(1).mean((1, 2)), atol=1e-4)
    yb = augment(c, AugmentConfig(**{**only, "brightness": 0.3}), _gen())
    ratio = yb / c
    assert torch.allclose(ratio, ratio[:, :1, :1, :1].expand_as(ratio), atol=1e-4)
    yg = augment(c, AugmentConfig(**{**only, "grayscale_p": 1.0}), _gen())
    assert torch.allclose(yg[:, 0], yg[:, 1]) and torch.allclose(yg[:, 1], yg[:, 2])


# ------------------------------------------------------------------ diffusion
def test_schedule_and_timesteps():
    b = squared_cosine_betas(100)
    assert b.shape == (100,) and float(b.min()) > 0 and float(b.max()) <= 0.999
    s = NoiseSchedule(100)
    assert torch.all(s.abar[1:] < s.abar[:-1]) and float(s.abar[-1]) < 1e-3 and float(s.abar[0]) > 0.99
    assert s.ddim_timesteps(10) == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert s.ddim_timesteps(100) == list(range(99, -1, -1))


def test_ddim_eta1_all_steps_equals_ddpm():
    s = NoiseSchedule(50)
    net = torch.nn.Sequential(torch.nn.Linear(4 + 1 + 3, 32), torch.nn.Tanh(), torch.nn.Linear(32, 4))
    den = lambda x, t, c: net(torch.cat([x, t.float().unsqueeze(-1) / 50, c], -1))  # noqa: E731
    cond = torch.randn(3, 3)
    a = s.sample_ddpm(den, cond, 4, 5, _gen(7))
    b = s.sample_ddim(den, cond, 4, 5, steps=50, eta=1.0, generator=_gen(7))
    assert a.shape == (3, 5, 4)
    assert torch.allclose(a, b, atol=1e-4)
    c = s.sample_ddim(den, cond, 4, 5, steps=10, eta=0.0, generator=_gen(7))
    assert not torch.allclose(a, c, atol=1e-3)


def test_diffusion_head_learns_toy_ddim_and_ddpm():
    torch.manual_seed(0)
    C = 8
    W = torch.randn(C, 4) / math.sqrt(C)

    def data(n, g):
        c = torch.randn(n, C, generator=g)
        return c, torch.tanh(c @ W * 1.5) * 0.8

    head, sch = DiffusionHead(C, 64, 2, 32), NoiseSchedule(100)
    opt = torch.optim.Adam(head.parameters(), 2e-3)
    g = _gen(1)
    losses = []
    for _ in range(500):
        c, x0 = data(256, g)
        loss = sch.loss(head, x0, c, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-50:]) < 0.3 * np.mean(losses[:20])
    c, x0 = data(64, _gen(5))
    base = x0.abs().mean().item()  # error of always answering 0 (the data mean)
    for s in (sch.sample_ddim(head, c, 4, 8, 10, 0.0, _gen(0)), sch.sample_ddpm(head, c, 4, 8, _gen(0))):
        assert s.shape == (64, 8, 4)
        assert (s.mean(1) - x0).abs().mean().item() < 0.12 * base


# ------------------------------------------------------------------ model
def test_policy_predict_shapes_and_units():
    m = normed_policy(tiny_cfg())
    x = torch.stack([Squares(3)[i]["images"] for i in range(3)])
    out = m.predict(x, n_samples=5)
    assert out.shape == (3, 5, 4) and out.dtype == torch.float32
    assert m.predict(x, sampler="ddpm", n_samples=2).shape == (3, 2, 4)
    assert m.predict(x[:, :, :, :, :].repeat_interleave(2, -1).repeat_interleave(2, -2)).shape == (3, 4, 4)  # resized
    # normalisation round trip and clipping keep predictions within the training range (minmax, clip 1)
    lo, hi = torch.tensor(m.norm_stats["min"]), torch.tensor(m.norm_stats["max"])
    assert torch.all(out >= lo - 1e-5) and torch.all(out <= hi + 1e-5)
    a, b = x[0, 0].permute(1, 2, 0).numpy(), x[0, 1].permute(1, 2, 0).numpy()
    mean, spread = m.predict_one(a, b)
    assert mean.shape == (4,) and spread.shape == (4,) and np.all(spread > 0)
    mm = normed_policy(tiny_cfg("mse"))
    assert mm.predict(x, n_samples=5).shape == (3, 1, 4)
    mean, spread = mm.predict_one(a, b)
    assert np.all(spread == 0)
    with pytest.raises(ValueError):
        m.predict(x[:, :1])
    with pytest.raises(RuntimeError, match="normalisation"):
        DeltaPolicy(tiny_cfg()).predict(x)


def test_end_to_end_mse_learns_squares(tmp_path):
    ds = Squares(512)
    tc = tiny_train_cfg(steps=150, batch=32, val_every=150)
    s = train(tc, tiny_cfg("mse"), ds, tmp_path / "p.safetensors")
    tr, va = split_indices(len(ds), tc.val_fraction, tc.val_block, tc.seed)
    d = ds.all_delta_p()
    baseline = float(np.hypot(*(d[va, :2] - d[tr, :2].mean(0)).T).mean() * 1000)
    assert s["val"]["mae_xy_mm"] < 0.3 * baseline, (s["val"], baseline)
    assert set(s["val"]["by_kind"]) == {"sweep", "wiggle"}


def test_end_to_end_diffusion_loss_falls(tmp_path):
    losses = []
    train(tiny_train_cfg(steps=80, batch=32, log_every=10), tiny_cfg(), Squares(256), tmp_path / "d.safetensors",
          progress=lambda step, total, loss, val: losses.append(loss))
    assert len(losses) == 8 and losses[-1] < 0.6 * losses[0], losses


def test_training_refuses_data_from_two_cameras(tmp_path):
    ds = Squares(16)
    ds.cameras = {(90.0, 0), (60.0, 4)}
    with pytest.raises(ValueError, match="different wrist cameras"):
        train(tiny_train_cfg(steps=1, batch=4), tiny_cfg(), ds, tmp_path / "c.safetensors")
    assert not (tmp_path / "c.safetensors").exists()
    ds.cameras = {(60.0, 4)}
    train(tiny_train_cfg(steps=1, batch=4), tiny_cfg(), ds, tmp_path / "c.safetensors")
    meta = json.loads((tmp_path / "c.json").read_text())
    assert (meta["config"]["cam_fovy_deg"], meta["config"]["cam_offsamples"]) == (60.0, 4)


# ------------------------------------------------------------------ checkpoints
def _safetensors_header(path) -> dict:
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8:8 + n])


def test_checkpoint_round_trip_fp32_exact_fp16_close_no_pickle(tmp_path):
    m = normed_policy(tiny_cfg())
    x = torch.stack([Squares(2)[i]["images"] for i in range(2)])
    p32 = save_checkpoint(tmp_path / "a.safetensors", m, train_summary={"steps": 1}, data_recipe={"objects": ["x"]})
    m2, meta = load_checkpoint(p32)
    sd, sd2 = m.state_dict(), m2.state_dict()
    assert sd.keys() == sd2.keys() and all(torch.equal(sd[k], sd2[k]) for k in sd)
    assert torch.equal(m.predict(x, generator=_gen(3)), m2.predict(x, generator=_gen(3)))
    assert meta["config"] == m.cfg.to_dict() and meta["norm_stats"] == m.norm_stats
    assert meta["data_recipe"] == {"objects": ["x"]} and meta["code_version"]
    assert PolicyConfig.from_dict(meta["config"]) == m.cfg

    p16 = save_checkpoint(tmp_path / "b.safetensors", m, fp16=True)
    hdr = _safetensors_header(p16)
    assert hdr["encoder.conv1.weight"]["dtype"] == "F16" and hdr["norm_center"]["dtype"] == "F32"
    m3, meta3 = load_checkpoint(p16)
    assert meta3["dtype"] == "float16" and p16.stat().st_size < 0.6 * p32.stat().st_size
    for k in sd:
        assert sd2[k].dtype == m3.state_dict()[k].dtype == torch.float32 or not sd[k].is_floating_point()
        assert torch.allclose(sd[k].float(), m3.state_dict()[k].float(), rtol=1e-3, atol=1e-4), k
    # No pickle anywhere: every file is safetensors (8-byte length + JSON header) or JSON.
    # (A safetensors file's first byte is the low byte of its header length, so it may well
    # be 0x80; the header parsing as JSON with our format tag is what rules out a pickle.)
    for f in tmp_path.iterdir():
        raw = f.read_bytes()
        assert not raw.startswith(b"PK\x03\x04"), f
        if f.suffix == ".safetensors":
            assert _safetensors_header(f)["__metadata__"]["format"] == "easyinsert-policy"
        else:
            assert not raw.startswith(b"\x80"), f
            json.loads(raw)


def test_checkpoint_errors_name_the_problem(tmp_path):
    m = normed_policy(tiny_cfg())
    p = save_checkpoint(tmp_path / "c.safetensors", m)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.safetensors")
    # weights truncated → sha mismatch; without verification → unreadable safetensors
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(p)
    with pytest.raises(CheckpointError, match="safetensors"):
        load_checkpoint(p, verify=False)
    p.write_bytes(raw)
    load_checkpoint(p)
    # sidecar config that does not fit the weights
    sc = sidecar_path(p)
    meta = json.loads(sc.read_text())
    meta["config"]["width"] = 16
    sc.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not match the model config"):
        load_checkpoint(p)
    sc.write_text("{ not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        read_meta(p)
    sc.unlink()
    with pytest.raises(CheckpointError, match="sidecar not found"):
        load_checkpoint(p)
    with pytest.raises(CheckpointError, match="normalisation"):
        save_checkpoint(tmp_path / "d.safetensors", DeltaPolicy(tiny_cfg()))


# ------------------------------------------------------------------ training state / resume
def test_step_batch_sampler_is_a_function_of_step():
    a = StepBatchSampler(np.arange(10, 30), batch=7, seed=3, start=0, stop=9)
    b = StepBatchSampler(np.arange(10, 30), batch=7, seed=3, start=4, stop=9)
    la, lb = list(a), list(b)
    assert la[4:] == lb and all(len(x) == 7 for x in la)
    # every epoch is a permutation: the first 20 drawn indices cover all 20 items
    flat = sum(la, [])
    assert sorted(flat[:20]) == list(range(10, 30))


def test_resume_after_crash_reproduces_uninterrupted_run(tmp_path):
    ds = Squares(96)
    cfg = tiny_cfg(augment=AugmentConfig(shift_px=2))  # exercise the augmentation RNG too
    tc = tiny_train_cfg(steps=6, ckpt_every=3)
    ref_losses: list[float] = []
    train(tc, cfg, ds, tmp_path / "ref.safetensors", progress=lambda s, t, l, v: ref_losses.append(l))

    class Crash(RuntimeError):
        pass

    def crash_at_4(step, total, loss, val):
        if step == 4:
            raise Crash

    out = tmp_path / "run.safetensors"
    with pytest.raises(Crash):
        train(tc, cfg, ds, out, progress=crash_at_4)
    js = read_train_state(out)
    assert js["step"] == 3
    assert [f.name for f in state_dir(out).glob("*.safetensors")] == ["state-00000003.safetensors"]
    resumed_losses: list[float] = []
    s = train(tc, cfg, ds, out, progress=lambda st, t, l, v: resumed_losses.append(l))
    assert s["resumed"] and s["start_step"] == 3 and s["steps"] == 6
    assert resumed_losses == ref_losses[3:]
    a, b = load_checkpoint(tmp_path / "ref.safetensors")[0].state_dict(), load_checkpoint(out)[0].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    ta = load_file(str(state_dir(tmp_path / "ref.safetensors") / "state-00000006.safetensors"))
    tb = load_file(str(state_dir(out) / "state-00000006.safetensors"))
    assert ta.keys() == tb.keys() and [k for k in ta if not torch.equal(ta[k], tb[k])] == []
    # a changed recipe is refused rather than silently mixed
    with pytest.raises(CheckpointError, match="lr"):
        train(tiny_train_cfg(steps=8, lr=1e-3), cfg, ds, out)


def test_cancel_saves_and_finetune_keeps_normalisation(tmp_path):
    ds = Squares(96)
    ev = threading.Event()
    out = tmp_path / "g.safetensors"

    def stop_at_2(step, total, loss, val):
        if step == 2:
            ev.set()

    s = train(tiny_train_cfg(steps=50), tiny_cfg(), ds, out, progress=stop_at_2, cancel=ev)
    assert s["cancelled"] and s["steps"] == 2 and read_train_state(out)["step"] == 2
    gen_stats = load_checkpoint(out)[1]["norm_stats"]

    class Shifted(Squares):  # new object: Δp distribution differs
        def all_delta_p(self):
            return super().all_delta_p() * 0.3 + 0.01

        def __getitem__(self, i):
            it = super().__getitem__(i)
            it["delta_p"] = it["delta_p"] * 0.3 + 0.01
            return it

    ft = tmp_path / "ft.safetensors"
    s2 = train(tiny_train_cfg(steps=3), None, Shifted(64, seed=1), ft, init_ckpt=out)
    assert not s2["resumed"]
    pol, meta = load_checkpoint(ft)
    assert meta["norm_stats"] == gen_stats and meta["data_recipe"]["init_ckpt"] == str(out)
    ft2 = tmp_path / "ft2.safetensors"
    train(tiny_train_cfg(steps=2, renormalize=True), None, Shifted(64, seed=1), ft2, init_ckpt=out)
    assert load_checkpoint(ft2)[1]["norm_stats"]["max"] != gen_stats["max"]
    with pytest.raises(CheckpointError, match="architecture"):
        train(tiny_train_cfg(steps=1), tiny_cfg(hidden=32), ds, tmp_path / "x.safetensors", init_ckpt=out)


def test_finetune_with_frozen_stages_keeps_them_and_trains_the_rest(tmp_path):
    """freeze_stages=2: the stem and layer1 of the shipped weights are those of the init
    checkpoint, bit for bit (EMA included); the later stages and the head moved."""
    init = tmp_path / "g.safetensors"
    train(tiny_train_cfg(steps=2), tiny_cfg(), Squares(64), init)
    ft = tmp_path / "ft.safetensors"
    train(tiny_train_cfg(steps=4, freeze_stages=2), None, Squares(64, seed=1), ft, init_ckpt=init)
    a, b = load_checkpoint(init)[0].state_dict(), load_checkpoint(ft)[0].state_dict()
    frozen = [k for k in a if k.startswith(("encoder.conv1.", "encoder.gn1.", "encoder.layer1."))]
    assert frozen and all(torch.equal(a[k], b[k]) for k in frozen)
    moved = [k for k in a if k.startswith(("encoder.layer2.", "head.")) and not torch.equal(a[k], b[k])]
    assert any(k.startswith("encoder.layer2.") for k in moved) and any(k.startswith("head.") for k in moved)
    with pytest.raises(ValueError, match="freeze_stages must be within 0..5"):
        tiny_train_cfg(freeze_stages=6)


def test_validate_reports_mm_and_degrees():
    m = normed_policy(tiny_cfg("mse"))
    v = validate(m, Squares(20), range(20), batch=8)
    assert v["n"] == 20 and {"mae_x_mm", "mae_y_mm", "mae_z_mm", "mae_yaw_deg", "mae_xy_mm"} <= set(v)
    # the labels are up to 50 mm / 28.6°, an untrained net must be in that ballpark, not in m / rad
    assert 1.0 < v["mae_x_mm"] < 200 and 0.5 < v["mae_yaw_deg"] < 90


def test_round_pairs_drop_only_the_yaw_term():
    """yaw_weight=0 makes the (mse) loss blind to that sample's Δψ label, and to nothing else."""
    m = normed_policy(tiny_cfg("mse"))
    ds = Squares(4)
    x = m.preprocess(torch.stack([ds[i]["images"] for i in range(4)]))
    d = torch.from_numpy(ds.all_delta_p()).clone()
    mask = torch.tensor([True, False, True, False])

    def loss(delta):
        with torch.no_grad():
            return float(m.loss(x, delta, torch.Generator().manual_seed(0), yaw_weight=mask.float()))

    d_yaw = d.clone()
    d_yaw[~mask, 3] += 0.4                 # change only the masked samples' yaw
    d_obs = d.clone()
    d_obs[mask, 3] += 0.4                  # change an observable sample's yaw
    d_xy = d.clone()
    d_xy[~mask, 0] += 0.02                 # change a masked sample's x
    assert loss(d_yaw) == pytest.approx(loss(d), abs=1e-6)
    assert abs(loss(d_obs) - loss(d)) > 1e-4 and abs(loss(d_xy) - loss(d)) > 1e-4


def test_diffusion_loss_weights_are_a_weighted_mean_of_eps_errors():
    """The ε-loss with weights is Σ w·(ε̂ − ε)² / Σ w over the very noise it drew."""
    sched = NoiseSchedule(100)
    x0, cond = torch.randn(6, 4), torch.randn(6, 3)
    zero = lambda xt, t, c: torch.zeros_like(xt)  # ε̂ = 0: the loss is the noise's own energy
    w = torch.ones(6, 4)
    w[::2, 3] = 0.0
    got = float(sched.loss(zero, x0, cond, torch.Generator().manual_seed(3), weight=w))
    g = torch.Generator().manual_seed(3)
    torch.randint(0, 100, (6,), generator=g)
    noise = torch.randn(6, 4, generator=g)
    assert got == pytest.approx(float((noise ** 2 * w).sum() / w.sum()), rel=1e-6)
    assert got != pytest.approx(float((noise ** 2).mean()), rel=1e-3)


def test_validate_yaw_error_counts_only_observable_samples():
    class Half(Squares):
        def __getitem__(self, i):
            return {**super().__getitem__(i), "yaw_observable": i % 2 == 0}

    m = normed_policy(tiny_cfg("mse"))
    ds = Half(20)
    v = validate(m, ds, range(20), batch=8)
    pred = m.predict(torch.stack([ds[i]["images"] for i in range(20)]))[:, 0, 3].double().numpy()
    err = np.degrees(np.abs(pred - ds.all_delta_p()[:, 3]))
    assert v["mae_yaw_deg"] == pytest.approx(err[::2].mean(), rel=1e-4)


# ------------------------------------------------------------------ controller
P = C2FParams()


def _rng():
    return np.random.default_rng(0)


def test_controller_phases_on_hand_made_cases():
    p = np.array([0.5, 0.0, 0.10, 0.0])
    # far in xy → phase 1, H above g
    d = np.array([0.05, 0.0, -0.08, 0.0])
    q, ph = c2f_step(p, d, P, _rng())
    g = oplus(p, d)
    assert ph == PHASE_COARSE and np.allclose(q, [g[0], g[1], g[2] + 0.06, g[3]])
    # large yaw only → phase 1
    assert c2f_step(p, [0.0, 0.0, -0.08, math.radians(25)], P, _rng())[1] == PHASE_COARSE
    # aligned and high → phase 2: xy/yaw of g, z = p_z − dz
    d = np.array([0.005, -0.004, -0.05, math.radians(5)])
    q, ph = c2f_step(p, d, P, _rng())
    g = oplus(p, d)
    assert ph == PHASE_FINE and np.allclose(q, [g[0], g[1], p[2] - 0.005, g[3]])
    # aligned and low (within 1 cm above goal) → phase 3 with ≤ 3 mm wiggle
    d = np.array([0.001, 0.001, -0.006, 0.0])
    q, ph = c2f_step(p, d, P, _rng())
    g = oplus(p, d)
    assert ph == PHASE_CONTACT and q[2] == pytest.approx(p[2] - 0.005)
    assert np.all(np.abs(q[:2] - g[:2]) <= 0.003) and not np.allclose(q[:2], g[:2])
    # tip 2 cm below the goal (missed the hole) → phase 1, back up to g_z + H
    d = np.array([0.0, 0.0, 0.02, 0.0])
    q, ph = c2f_step(p, d, P, _rng())
    assert ph == PHASE_COARSE and q[2] == pytest.approx(p[2] + 0.02 + 0.06)
    # thresholds are strict and are parameters
    assert c2f_step(p, [0.02, 0.0, -0.05, 0.0], P, _rng())[1] == PHASE_FINE
    assert c2f_step(p, [0.02, 0.0, -0.05, 0.0], C2FParams(xy_coarse_m=0.015), _rng())[1] == PHASE_COARSE
    assert c2f_step(p, [0.0, 0.0, -0.05, 0.0], C2FParams(fine_z_gate_m=0.06), _rng())[1] == PHASE_CONTACT
    # hold_while_descending: a plug going in goes straight down from where it is, with no draw;
    # off (the paper) or not descending, the same wiggle as before from the same generator
    d = np.array([0.001, 0.001, -0.006, 0.02])
    paper = C2FParams(hold_while_descending=False)
    assert P.hold_while_descending                       # the default since session 19
    rng = _rng()
    q, ph = c2f_step(p, d, P, rng, descending=True)
    assert ph == PHASE_CONTACT and np.allclose(q, [p[0], p[1], p[2] - 0.005, p[3]])
    assert np.allclose(c2f_step(p, d, P, rng)[0], c2f_step(p, d, paper, _rng())[0])
    assert np.allclose(c2f_step(p, d, paper, _rng(), descending=True)[0], c2f_step(p, d, paper, _rng())[0])
    # hold_in_hole_m: inside the hole, stalled or not, straight down from where it is with no
    # draw, unless the policy puts the goal more than noise_m away; off, in_hole changes nothing
    hole = C2FParams(hold_in_hole_m=0.003)
    assert P.hold_in_hole_m is None
    rng = _rng()
    q, ph = c2f_step(p, d, hole, rng, stalled=True, in_hole=True)
    assert ph == PHASE_CONTACT and np.allclose(q, [p[0], p[1], p[2] - 0.005, p[3]])
    assert np.allclose(c2f_step(p, d, hole, rng, stalled=True)[0], c2f_step(p, d, P, _rng(), stalled=True)[0])
    far = np.array([0.003, 0.001, -0.006, 0.02])           # |Δxy| 3.2 mm > noise_m
    assert np.allclose(c2f_step(p, far, hole, _rng(), in_hole=True)[0], c2f_step(p, far, P, _rng())[0])
    assert np.allclose(c2f_step(p, d, P, _rng(), in_hole=True)[0], c2f_step(p, d, P, _rng())[0])


def test_reversal_gain_halves_on_a_swing_only():
    """damp_reversals: the free-space gain halves when Δxy reverses (both above 3 mm), not
    for a turn, a small reversal or the first iteration, and never below min_xy_gain; off,
    it is 1 whatever came before; phases 1 and 2 move xy by the gain, phase 3 by the whole Δxy."""
    on = C2FParams()
    assert on.damp_reversals                              # the default since session 21
    assert reversal_gain(0.5, 3, [0.01, 0.0], [-0.01, 0.001], C2FParams(damp_reversals=False)) == (1.0, 0)
    assert reversal_gain(1.0, 0, None, [0.01, 0.0], on) == (1.0, 0)
    one = C2FParams(reversals_to_damp=1)                  # every reversal halves the gain
    assert reversal_gain(1.0, 0, [0.01, 0.0], [-0.02, 0.002], one) == (0.5, 1)
    assert reversal_gain(0.5, 1, [0.01, 0.0], [0.0, 0.01], one) == (0.5, 0)      # a right angle is a turn
    assert reversal_gain(1.0, 0, [0.002, 0.0], [-0.01, 0.0], one) == (1.0, 0)    # 2 mm: noise
    assert reversal_gain(0.25, 4, [0.01, 0.0], [-0.01, 0.0], one) == (0.25, 5)   # the floor
    assert on.reversals_to_damp == 2                      # the default: one overshoot is not a swing
    assert reversal_gain(1.0, 0, [0.01, 0.0], [-0.01, 0.0], on) == (1.0, 1)
    assert reversal_gain(1.0, 1, [-0.01, 0.0], [0.01, 0.0], on) == (0.5, 2)
    assert reversal_gain(0.5, 2, [0.01, 0.0], [-0.01, 0.0], on) == (0.25, 3)
    with pytest.raises(ValueError, match="min_xy_gain"):
        C2FParams(min_xy_gain=0.0)
    with pytest.raises(ValueError, match="reversals_to_damp"):
        C2FParams(reversals_to_damp=0)
    p = np.array([0.5, 0.1, 0.10, 0.0])
    q, ph = c2f_step(p, [0.04, 0.0, -0.05, 0.0], on, _rng(), xy_gain=0.5)
    assert ph == PHASE_COARSE and q[0] == pytest.approx(0.52) and q[2] == pytest.approx(0.11)
    q, ph = c2f_step(p, [0.01, 0.0, -0.05, 0.0], on, _rng(), xy_gain=0.5)
    assert ph == PHASE_FINE and q[0] == pytest.approx(0.505)
    d = [0.002, 0.0, -0.004, 0.0]
    assert np.allclose(c2f_step(p, d, on, _rng(), xy_gain=0.5)[0], c2f_step(p, d, on, _rng())[0])


def test_controller_uses_oplus_in_tcp_yaw_frame():
    p = np.array([0.5, 0.1, 0.10, math.pi / 2])  # TCP x axis points along world +y
    d = np.array([0.01, 0.0, -0.05, 0.1])
    q, ph = c2f_step(p, d, P, _rng())
    assert ph == PHASE_FINE
    assert np.allclose(q[:2], [0.5, 0.11]) and q[3] == pytest.approx(math.pi / 2 + 0.1)
    assert np.allclose(q[:2], oplus(p, d)[:2])
    assert np.allclose(direct_step(p, d), oplus(p, d))
    # and the label convention closes the loop: p ⊕ (g ⊖ p) = g
    goal = np.array([0.55, 0.05, 0.02, 0.3])
    assert np.allclose(direct_step(p, ominus(goal, p, 1)), goal)


def test_controller_noise_independent_or_shared():
    p = np.array([0.5, 0.0, 0.01, 0.0])
    d = np.zeros(4)
    rng = _rng()
    u = np.array([c2f_step(p, d, P, rng)[0][:2] - p[:2] for _ in range(200)])
    assert np.abs(u).max() <= 0.003 and np.abs(u[:, 0] - u[:, 1]).max() > 1e-3
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.3
    shared = C2FParams(noise_shared_xy=True)
    v = np.array([c2f_step(p, d, shared, rng)[0][:2] - p[:2] for _ in range(20)])
    assert np.allclose(v[:, 0], v[:, 1])
    # phases 1/2 draw no randomness: the rng state is untouched
    r = _rng()
    c2f_step(p, [0.1, 0, 0, 0], P, r)
    assert r.uniform() == _rng().uniform()
    # optional floor on the push below the goal
    q, _ = c2f_step(p, [0, 0, 0.005, 0], C2FParams(max_push_below_goal_m=0.002), _rng())
    assert q[2] == pytest.approx(p[2] + 0.005 - 0.002)
    # the paper's controller never touches yaw in phase 3; the optional yaw wiggle stays in bounds
    assert all(c2f_step(p, d, P, rng)[0][3] == p[3] for _ in range(20))
    w = np.array([c2f_step(p, d, C2FParams(yaw_noise_rad=0.2), rng)[0][3] - p[3] for _ in range(200)])
    assert np.abs(w).max() <= 0.2 and w.std() > 0.05
    # the optional light press: only a phase-3 step after a stall presses contact_press_m below the
    # measured tip; the paper's (None) presses d_z whether stalled or not, and draws the same wiggle
    light = C2FParams(contact_press_m=0.002)
    q, ph = c2f_step(p, d, light, _rng(), stalled=True)
    assert ph == PHASE_CONTACT and q[2] == pytest.approx(p[2] - 0.002)
    assert c2f_step(p, d, light, _rng())[0][2] == pytest.approx(p[2] - P.dz_m)
    paper = c2f_step(p, d, P, _rng(), stalled=True)[0]
    assert paper[2] == pytest.approx(p[2] - P.dz_m) and np.allclose(paper[:2], q[:2])
    assert c2f_step(p, [0.0, 0.0, -0.05, 0.0], light, _rng(), stalled=False)[1] == PHASE_FINE
    # a press no deeper than stall_m would never read as a descent: refused, naming both
    for v in ("0", "0.001"):
        with pytest.raises(ValueError, match="contact_press_m .* must exceed stall_m"):
            c2f_overrides([f"contact_press_m={v}"])
    assert c2f_overrides(["contact_press_m=0.002"]) == {"contact_press_m": 0.002}


def test_oracle_delta_noise_and_symmetry():
    p = np.array([0.5, 0.0, 0.1, 0.2])
    goal = np.array([0.53, 0.02, 0.01, 0.2 + math.radians(40)])
    rng = np.random.default_rng(1)
    true = ominus(goal, p, 1)
    ds = np.array([oracle_delta(p, goal, 1, rng) for _ in range(4000)])
    assert np.allclose(ds.mean(0)[:3], true[:3], atol=3e-4) and ds.mean(0)[3] == pytest.approx(true[3], abs=3e-3)
    assert np.allclose(ds.std(0)[:3], 0.003, rtol=0.1) and ds.std(0)[3] == pytest.approx(math.radians(3), rel=0.1)
    d4 = np.array([oracle_delta(p, goal, 4, rng) for _ in range(500)])
    assert np.all(np.abs(d4[:, 3]) <= math.pi / 4 + 1e-12)
    assert np.all(np.array([oracle_delta(p, goal, 0, rng) for _ in range(10)])[:, 3] == 0)


def test_soup_averages_weights_and_refuses_other_normalisation(tiny_ckpt, tmp_path):
    """tools/soup.py: the average of a checkpoint and a perturbed copy is their midpoint,
    tensor by tensor, and loads like any checkpoint; another Δp normalisation, other
    architectures or weights that do not sum to 1 are refused with the reason."""
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from soup import soup

    from policy.checkpoint import load_checkpoint, save_checkpoint
    from policy.model import DeltaPolicy, PolicyConfig

    a, meta = load_checkpoint(tiny_ckpt)
    b, _ = load_checkpoint(tiny_ckpt)
    with torch.no_grad():
        for p in b.parameters():
            p.add_(1.0)
    pb = save_checkpoint(tmp_path / "b.safetensors", b)
    out = soup([str(tiny_ckpt), str(pb)], [0.5, 0.5], str(tmp_path / "s.safetensors"))
    s, smeta = load_checkpoint(out)
    for (k, va), vs in zip(a.state_dict().items(), s.state_dict().values()):
        if va.is_floating_point() and k in dict(a.named_parameters()):
            assert torch.allclose(vs, va + 0.5, atol=1e-5), k
    assert smeta["norm_stats"] == meta["norm_stats"] and len(smeta["data_recipe"]["soup_of"]) == 2
    b.norm_stats = {**b.norm_stats, "max": [x * 2 for x in b.norm_stats["max"]]}
    pc = save_checkpoint(tmp_path / "c.safetensors", b)
    with pytest.raises(SystemExit, match="normalises"):
        soup([str(tiny_ckpt), str(pc)], [0.5, 0.5], str(tmp_path / "x.safetensors"))
    other = DeltaPolicy(PolicyConfig(width=8, image_size=96, n_samples=2, hidden=16, cond_dim=32))
    other.norm_stats = meta["norm_stats"]
    pd = save_checkpoint(tmp_path / "d.safetensors", other)
    with pytest.raises(SystemExit, match="architecture"):
        soup([str(tiny_ckpt), str(pd)], [0.5, 0.5], str(tmp_path / "y.safetensors"))
    with pytest.raises(SystemExit, match="sum to 1"):
        soup([str(tiny_ckpt), str(pb)], [0.7, 0.7], str(tmp_path / "z.safetensors"))
    assert not any((tmp_path / n).exists() for n in ("x.safetensors", "y.safetensors", "z.safetensors"))


class _ScriptedCell:
    """A stand-in workcell for the rollout's bookkeeping: the tip goes down as far as it is
    sent but not below a floor that the test moves (a face, then a wedge part-way into a
    hole), and stays 0.5 mm off the axis (friction holds it there)."""

    symmetry = 1

    class data:
        time = 0.0

    def __init__(self):
        self.p = np.array([0.5, 0.0, 0.040, 0.0])
        self.floor = 0.028
        self.goal = np.array([0.5, 0.0005, 0.020, 0.0])

    def randomize(self, rng, socket=True):
        pass

    def goal_true(self):
        return self.goal

    def teleport(self, p):
        self.p = np.array([0.5, 0.0, 0.040, 0.0])

    def axis_error_mm(self):
        return 1.0

    def tcp_pose(self):
        return self.p.copy()

    def move_to(self, q, timeout_s, on_tick=None):
        self.data.time += 0.1
        self.p = np.array([self.p[0], self.p[1], max(q[2], self.floor), q[3]])

    def success(self):
        return False


def test_the_rollout_holds_a_plug_wedged_in_the_hole():
    """hold_in_hole_m: the rollout marks where the plug first rests on a face; 3 mm below it
    a stalled phase-3 step goes straight down from the measured pose (no wiggle), while on the
    face it still wiggles."""
    from policy.rollout import InsertionRollout, RolloutConfig

    wc = _ScriptedCell()
    cfg = RolloutConfig(c2f=C2FParams(hold_in_hole_m=0.003), max_iters=12)
    r = InsertionRollout(wc, lambda a, b: ominus(wc.goal_true(), wc.tcp_pose(), 1)[None], cfg,
                         start=np.array([0.5, 0.0, 0.040, 0.0]))
    wc.render = lambda: (None, None)
    for _ in range(3):              # down to the face 8 mm above the seat, then resting on it
        r.iterate()
    on_face = r.iterate()
    assert on_face.phase == PHASE_CONTACT and not np.allclose(on_face.p_next[:2], on_face.p_meas[:2])
    wc.floor = 0.024                # it slips 4 mm in, and wedges there
    r.iterate()
    for _ in range(3):
        t = r.iterate()
        assert t.phase == PHASE_CONTACT and np.allclose(t.p_next[:2], t.p_meas[:2]) and t.p_next[3] == t.p_meas[3]
        assert t.p_next[2] == pytest.approx(t.p_meas[2] - 0.005)


def test_damped_reversals_converge_where_an_over_read_swings():
    """A policy that reads every offset 2.2× too far: Algorithm 1's full step overshoots by
    1.2× the error each iteration and the plug swings ever wider across the goal; with
    damp_reversals the gain halves after the first swings and the error falls below 1 mm."""
    from policy.rollout import InsertionRollout, RolloutConfig

    def final_xy_error_mm(params):
        wc = _ScriptedCell()
        wc.floor = -1.0                                   # free space all the way down
        wc.goal = np.array([0.53, 0.0, -0.10, 0.0])     # 30 mm off in x, 14 cm below
        wc.move_to = lambda q, timeout_s, on_tick=None: setattr(wc, "p", np.asarray(q, dtype=float).copy())
        wc.render = lambda: (None, None)
        over = np.array([2.2, 2.2, 1.0, 1.0])
        r = InsertionRollout(wc, lambda a, b: (ominus(wc.goal_true(), wc.tcp_pose(), 1) * over)[None],
                             RolloutConfig(c2f=params, max_iters=10), start=np.array([0.5, 0.0, 0.040, 0.0]))
        ticks = [r.iterate() for _ in range(10)]
        assert all(t.phase in (PHASE_COARSE, PHASE_FINE) for t in ticks)   # never in contact here
        return 1000 * float(np.hypot(*(wc.p[:2] - wc.goal[:2])))

    assert final_xy_error_mm(C2FParams(damp_reversals=False)) > 30.0
    assert final_xy_error_mm(C2FParams()) < 1.0
    assert final_xy_error_mm(C2FParams(reversals_to_damp=1)) < 1.0

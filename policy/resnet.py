"""ResNet18 with GroupNorm: the shared image encoder of the Δp policy (SPEC §5).

Architecture: torchvision's ResNet18 (BasicBlock, layers [2, 2, 2, 2], 7×7/2 stem + 3×3/2
max-pool) with every BatchNorm replaced by GroupNorm, and the classifier replaced by a
global average pool. GroupNorm, as in Diffusion Policy (Chi et al. 2023), because batch
statistics are a poor fit for small, highly correlated robot batches and for the EMA of
weights used in training; it also makes train and eval behave identically.

Shapes: input ``(N, 3, H, W)`` float, RGB in [0, 1] (ImageNet mean/std normalisation is
applied inside, so callers never have to remember it); output ``(N, 8 * width)``.
The network is fully convolutional, so any ``H, W`` >= 32 works; 96–224 px is the
intended range (96 px: final feature map 3×3; 224 px: 7×7).

At ``width=64`` the trunk has 11,176,512 parameters, exactly torchvision's ResNet18 minus
its 1000-way fc layer (GroupNorm has the same affine parameters as BatchNorm).

ImageNet weights (optional, local only, never downloaded): :func:`load_imagenet_safetensors`
reads a torchvision-format ResNet18 ``state_dict`` saved with ``safetensors``, e.g. made
once on a machine that has torchvision::

    import torchvision, safetensors.torch as st
    sd = torchvision.models.resnet18(weights="IMAGENET1K_V1").state_dict()
    st.save_file(sd, "resnet18_imagenet.safetensors")

What transfers (only at ``width=64``): every convolution kernel (stem, all blocks, and the
1×1 downsample projections), i.e. all 11.17 M conv weights. What cannot transfer: the
BatchNorm running mean/variance (GroupNorm normalises per sample over channel groups, so
the statistics have no counterpart) and the fc classifier (not used). The BatchNorm affine
``weight``/``bias`` can optionally be copied into the GroupNorm affine (``copy_norm_affine``),
but because the two layers normalise differently this is only a heuristic initialisation;
the default, as in Diffusion Policy's BN→GN replacement, is to keep GroupNorm's identity
affine (weight 1, bias 0).
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

# ImageNet statistics (RGB), used by every torchvision model; kept even when training from
# scratch because they merely centre the inputs.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# Trunk parameter count of torchvision resnet18 (11,689,512) minus fc (512*1000 + 1000).
RESNET18_TRUNK_PARAMS = 11_176_512


def gn_groups(channels: int, per_group: int = 16) -> int:
    """Number of GroupNorm groups for ``channels``: about ``channels // per_group``
    (Diffusion Policy's rule), at least 1, and always a divisor of ``channels``."""
    g = max(1, channels // per_group)
    while channels % g:
        g -= 1
    return g


def _gn(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(gn_groups(channels), channels)


class BasicBlock(nn.Module):
    """ResNet BasicBlock (two 3×3 convs) with GroupNorm. Names mirror torchvision
    (``conv1``, ``conv2``, ``downsample.0``) so ImageNet conv kernels map one to one."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.gn1 = _gn(out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.gn2 = _gn(out_ch)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), _gn(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idt = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.gn1(self.conv1(x)), inplace=True)
        out = self.gn2(self.conv2(out))
        return F.relu(out + idt, inplace=True)


class ResNet18GN(nn.Module):
    """ResNet18-GN trunk + global average pool (or the flattened final map).

    Args:
        width: channels of the first stage (64 = standard ResNet18); stages use
            ``width, 2w, 4w, 8w``. Lower widths (32, 16) cut the cost ~quadratically for
            CPU training; ImageNet weights need 64.
        in_channels: input channels (3 for RGB).
        zero_init_residual: zero the last GroupNorm weight of each block so every block
            starts as identity (Goyal et al. 2017); helps from-scratch training.

        pool: "avg" (global average, ``out_dim = 8 * width``) or "spatial" (the stride-32
            map flattened, ``out_dim = 8 * width * ceil(image_size / 32)**2``).

    ``forward``: ``(N, 3, H, W)`` float in [0, 1] → ``(N, out_dim)``.
    """

    def __init__(self, width: int = 64, in_channels: int = 3, zero_init_residual: bool = True,
                 pool: str = "avg", image_size: int = 96):
        super().__init__()
        if width < 4:
            raise ValueError(f"width must be >= 4, got {width}")
        if pool not in ("avg", "spatial"):
            raise ValueError(f"pool must be 'avg' or 'spatial', got {pool!r}")
        self.width = width
        self.pool = pool
        # layer4 is at stride 32: a 96 px image leaves a 3 x 3 map.
        self.map_hw = -(-image_size // 32)
        self.out_dim = 8 * width * (self.map_hw ** 2 if pool == "spatial" else 1)
        self.conv1 = nn.Conv2d(in_channels, width, 7, 2, 3, bias=False)
        self.gn1 = _gn(width)
        chans = [width, 2 * width, 4 * width, 8 * width]
        layers = []
        c_in = width
        for i, c in enumerate(chans):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(BasicBlock(c_in, c, stride), BasicBlock(c, c, 1)))
            c_in = c
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.register_buffer("pix_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pix_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.GroupNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        if zero_init_residual:
            for m in self.modules():
                if isinstance(m, BasicBlock):
                    nn.init.zeros_(m.gn2.weight)

    #: The trunk in input order, for freezing a prefix of it (fine-tuning): the stem
    #: (conv1 + gn1), then the four residual stages.
    STAGES = (("conv1", "gn1"), ("layer1",), ("layer2",), ("layer3",), ("layer4",))

    def freeze_stages(self, k: int) -> int:
        """Stop gradients in the first `k` entries of :attr:`STAGES` (0 = train all).

        Their weights stay as loaded and autograd never walks back through them (the input
        needs no gradient), so a step skips their backward pass: on the early, full-
        resolution stages that is most of the encoder's backward cost. Returns the number
        of parameters frozen."""
        if not 0 <= k <= len(self.STAGES):
            raise ValueError(f"freeze_stages must be within 0..{len(self.STAGES)}, got {k}")
        n = 0
        for names in self.STAGES[:k]:
            for name in names:
                for p in getattr(self, name).parameters():
                    p.requires_grad_(False)
                    n += p.numel()
        return n

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) float RGB in [0, 1] → (N, 8·width) pooled features."""
        if x.dim() != 4 or x.shape[1] != self.conv1.in_channels:
            raise ValueError(f"expected (N, {self.conv1.in_channels}, H, W), got {tuple(x.shape)}")
        x = (x - self.pix_mean) / self.pix_std
        x = F.relu(self.gn1(self.conv1(x)), inplace=True)
        x = F.max_pool2d(x, 3, 2, 1)
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        if self.pool == "spatial":
            # Keep the cells apart: a global average mixes the small socket's edge
            # orientations with the table's (which rotate with the camera too), and the
            # yaw cue is lost (measured: predicted Δψ slope ≈ 0 with "avg").
            return torch.flatten(x, 1)
        return torch.flatten(F.adaptive_avg_pool2d(x, 1), 1)


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# torchvision key -> our key for the optional norm-affine copy.
_BN_TO_GN = [
    (re.compile(r"^bn1\.(weight|bias)$"), r"gn1.\1"),
    (re.compile(r"^(layer\d\.\d)\.bn([12])\.(weight|bias)$"), r"\1.gn\2.\3"),
    (re.compile(r"^(layer\d\.\d\.downsample)\.1\.(weight|bias)$"), r"\1.1.\2"),
]
_CONV_KEY = re.compile(r"^(conv1|layer\d\.\d\.conv[12]|layer\d\.\d\.downsample\.0)\.weight$")


def load_imagenet_safetensors(
    model: ResNet18GN, path: str | os.PathLike, copy_norm_affine: bool = False
) -> dict[str, list[str]]:
    """Load local torchvision-format ResNet18 ImageNet weights (a safetensors file) into
    ``model`` in place. Never downloads anything.

    Transfers all conv kernels; optionally the BN affine into the GN affine; drops BN
    running statistics and ``fc``. Keys may carry a ``module.`` / ``backbone.`` prefix.

    Returns ``{"loaded": [our keys], "skipped": [their keys]}``.
    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the key for a
    width/shape mismatch or a file that is not a ResNet18 state dict.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ImageNet weights file not found: {path}")
    if model.width != 64:
        raise ValueError(f"ImageNet weights need width=64, this encoder has width={model.width}")
    try:
        theirs = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:  # corrupt / not safetensors
        raise ValueError(f"{path}: not a readable safetensors file ({e})") from e
    theirs = {re.sub(r"^(module\.|backbone\.|encoder\.)+", "", k): v for k, v in theirs.items()}
    ours = model.state_dict()
    loaded, skipped = [], []
    with torch.no_grad():
        for k, v in theirs.items():
            dst = None
            if _CONV_KEY.match(k):
                dst = k
            elif copy_norm_affine:
                for pat, rep in _BN_TO_GN:
                    if pat.match(k):
                        dst = pat.sub(rep, k)
                        break
            if dst is None:
                skipped.append(k)
                continue
            if dst not in ours:
                raise ValueError(f"{path}: key {k!r} has no counterpart {dst!r} in ResNet18GN")
            if tuple(ours[dst].shape) != tuple(v.shape):
                raise ValueError(
                    f"{path}: shape mismatch for {k!r}: file {tuple(v.shape)}, model {tuple(ours[dst].shape)}"
                )
            ours[dst].copy_(v.to(ours[dst].dtype))
            loaded.append(dst)
    n_conv = sum(1 for k in ours if _CONV_KEY.match(k))
    got_conv = sum(1 for k in loaded if _CONV_KEY.match(k))
    if got_conv != n_conv:
        raise ValueError(f"{path}: only {got_conv}/{n_conv} conv kernels found; not a ResNet18 state dict?")
    return {"loaded": loaded, "skipped": skipped}

"""Inception-v3 (Szegedy et al. 2016) up to its 2048-d pool features: the network FID uses.

Written out here so that FID needs neither torchvision nor a download: the parameter names are
torchvision's, so a state dict saved from ``torchvision.models.inception_v3`` or the standard
FID weights (pytorch-fid's ``pt_inception-2015-12-05-*.pth``, TF-Slim's graph ported to
PyTorch) load as they are. ``fid_variant=True`` reproduces that port's pooling quirks
(average pools that exclude padding; max instead of average pool in the last block), which
FID numbers comparable with the literature need.

Input: (B, 3, 299, 299) RGB in [0, 1]; output: (B, 2048) pool3 features.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from dg3dlab.core.errors import CheckpointError


class BasicConv2d(nn.Module):
    """Convolution (no bias) → batch norm (eps 0.001) → ReLU; ``kw``: the Conv2d arguments."""

    def __init__(self, cin: int, cout: int, **kw):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, bias=False, **kw)
        self.bn = nn.BatchNorm2d(cout, eps=0.001)

    def forward(self, x):
        """(B, C_in, H, W) → (B, C_out, H', W') (H', W' as the convolution's stride and padding)."""
        return F.relu(self.bn(self.conv(x)))


def _avg(x, fid: bool):
    return F.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=not fid)


class InceptionA(nn.Module):
    """The 35 × 35 block (Mixed_5b–d): 1×1, 5×5, double 3×3 and pooled 1×1 branches, concatenated."""

    def __init__(self, cin: int, pool_features: int, fid: bool):
        super().__init__()
        self.fid = fid
        self.branch1x1 = BasicConv2d(cin, 64, kernel_size=1)
        self.branch5x5_1 = BasicConv2d(cin, 48, kernel_size=1)
        self.branch5x5_2 = BasicConv2d(48, 64, kernel_size=5, padding=2)
        self.branch3x3dbl_1 = BasicConv2d(cin, 64, kernel_size=1)
        self.branch3x3dbl_2 = BasicConv2d(64, 96, kernel_size=3, padding=1)
        self.branch3x3dbl_3 = BasicConv2d(96, 96, kernel_size=3, padding=1)
        self.branch_pool = BasicConv2d(cin, pool_features, kernel_size=1)

    def forward(self, x):
        """(B, C_in, H, W) → (B, 224 + pool_features, H, W)."""
        return torch.cat([self.branch1x1(x),
                          self.branch5x5_2(self.branch5x5_1(x)),
                          self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x))),
                          self.branch_pool(_avg(x, self.fid))], 1)


class InceptionB(nn.Module):
    """Grid reduction 35 → 17 (Mixed_6a): stride-2 3×3, double 3×3 and max-pool branches."""

    def __init__(self, cin: int):
        super().__init__()
        self.branch3x3 = BasicConv2d(cin, 384, kernel_size=3, stride=2)
        self.branch3x3dbl_1 = BasicConv2d(cin, 64, kernel_size=1)
        self.branch3x3dbl_2 = BasicConv2d(64, 96, kernel_size=3, padding=1)
        self.branch3x3dbl_3 = BasicConv2d(96, 96, kernel_size=3, stride=2)

    def forward(self, x):
        """(B, C_in, H, W) → (B, 480 + C_in, (H − 3) // 2 + 1, (W − 3) // 2 + 1)."""
        return torch.cat([self.branch3x3(x),
                          self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x))),
                          F.max_pool2d(x, 3, stride=2)], 1)


class InceptionC(nn.Module):
    """The 17 × 17 block (Mixed_6b–e): 1×1, factorised 7×7 (``c7`` channels inside), double
    factorised 7×7 and pooled 1×1 branches, concatenated."""

    def __init__(self, cin: int, c7: int, fid: bool):
        super().__init__()
        self.fid = fid
        self.branch1x1 = BasicConv2d(cin, 192, kernel_size=1)
        self.branch7x7_1 = BasicConv2d(cin, c7, kernel_size=1)
        self.branch7x7_2 = BasicConv2d(c7, c7, kernel_size=(1, 7), padding=(0, 3))
        self.branch7x7_3 = BasicConv2d(c7, 192, kernel_size=(7, 1), padding=(3, 0))
        self.branch7x7dbl_1 = BasicConv2d(cin, c7, kernel_size=1)
        self.branch7x7dbl_2 = BasicConv2d(c7, c7, kernel_size=(7, 1), padding=(3, 0))
        self.branch7x7dbl_3 = BasicConv2d(c7, c7, kernel_size=(1, 7), padding=(0, 3))
        self.branch7x7dbl_4 = BasicConv2d(c7, c7, kernel_size=(7, 1), padding=(3, 0))
        self.branch7x7dbl_5 = BasicConv2d(c7, 192, kernel_size=(1, 7), padding=(0, 3))
        self.branch_pool = BasicConv2d(cin, 192, kernel_size=1)

    def forward(self, x):
        """(B, C_in, H, W) → (B, 768, H, W)."""
        dbl = x
        for layer in (self.branch7x7dbl_1, self.branch7x7dbl_2, self.branch7x7dbl_3,
                      self.branch7x7dbl_4, self.branch7x7dbl_5):
            dbl = layer(dbl)
        return torch.cat([self.branch1x1(x),
                          self.branch7x7_3(self.branch7x7_2(self.branch7x7_1(x))),
                          dbl,
                          self.branch_pool(_avg(x, self.fid))], 1)


class InceptionD(nn.Module):
    """Grid reduction 17 → 8 (Mixed_7a): stride-2 3×3, 7×7-then-stride-2-3×3 and max-pool branches."""

    def __init__(self, cin: int):
        super().__init__()
        self.branch3x3_1 = BasicConv2d(cin, 192, kernel_size=1)
        self.branch3x3_2 = BasicConv2d(192, 320, kernel_size=3, stride=2)
        self.branch7x7x3_1 = BasicConv2d(cin, 192, kernel_size=1)
        self.branch7x7x3_2 = BasicConv2d(192, 192, kernel_size=(1, 7), padding=(0, 3))
        self.branch7x7x3_3 = BasicConv2d(192, 192, kernel_size=(7, 1), padding=(3, 0))
        self.branch7x7x3_4 = BasicConv2d(192, 192, kernel_size=3, stride=2)

    def forward(self, x):
        """(B, C_in, H, W) → (B, 512 + C_in, (H − 3) // 2 + 1, (W − 3) // 2 + 1)."""
        b7 = self.branch7x7x3_4(self.branch7x7x3_3(self.branch7x7x3_2(self.branch7x7x3_1(x))))
        return torch.cat([self.branch3x3_2(self.branch3x3_1(x)), b7,
                          F.max_pool2d(x, 3, stride=2)], 1)


class InceptionE(nn.Module):
    """The 8 × 8 block (Mixed_7b–c): 1×1, split 3×3, split double 3×3 and pooled 1×1 branches;
    ``max_pool``: the FID port's max pool (instead of average) before the pool branch."""

    def __init__(self, cin: int, fid: bool, max_pool: bool = False):
        super().__init__()
        self.fid, self.max_pool = fid, max_pool
        self.branch1x1 = BasicConv2d(cin, 320, kernel_size=1)
        self.branch3x3_1 = BasicConv2d(cin, 384, kernel_size=1)
        self.branch3x3_2a = BasicConv2d(384, 384, kernel_size=(1, 3), padding=(0, 1))
        self.branch3x3_2b = BasicConv2d(384, 384, kernel_size=(3, 1), padding=(1, 0))
        self.branch3x3dbl_1 = BasicConv2d(cin, 448, kernel_size=1)
        self.branch3x3dbl_2 = BasicConv2d(448, 384, kernel_size=3, padding=1)
        self.branch3x3dbl_3a = BasicConv2d(384, 384, kernel_size=(1, 3), padding=(0, 1))
        self.branch3x3dbl_3b = BasicConv2d(384, 384, kernel_size=(3, 1), padding=(1, 0))
        self.branch_pool = BasicConv2d(cin, 192, kernel_size=1)

    def forward(self, x):
        """(B, C_in, H, W) → (B, 2048, H, W)."""
        b3 = self.branch3x3_1(x)
        dbl = self.branch3x3dbl_2(self.branch3x3dbl_1(x))
        # The FID port's last block max-pools here (a quirk of the TF graph it was taken from).
        pooled = F.max_pool2d(x, 3, stride=1, padding=1) if self.max_pool else _avg(x, self.fid)
        return torch.cat([self.branch1x1(x),
                          self.branch3x3_2a(b3), self.branch3x3_2b(b3),
                          self.branch3x3dbl_3a(dbl), self.branch3x3dbl_3b(dbl),
                          self.branch_pool(pooled)], 1)


class InceptionV3Features(nn.Module):
    """Inception-v3 trunk → (B, 2048) average-pooled features. ``num_classes`` only shapes the
    (unused) classifier so that checkpoints with one load strictly (1008 in the FID weights)."""

    def __init__(self, fid_variant: bool = True, num_classes: int = 1008):
        super().__init__()
        fid = fid_variant
        self.Conv2d_1a_3x3 = BasicConv2d(3, 32, kernel_size=3, stride=2)
        self.Conv2d_2a_3x3 = BasicConv2d(32, 32, kernel_size=3)
        self.Conv2d_2b_3x3 = BasicConv2d(32, 64, kernel_size=3, padding=1)
        self.Conv2d_3b_1x1 = BasicConv2d(64, 80, kernel_size=1)
        self.Conv2d_4a_3x3 = BasicConv2d(80, 192, kernel_size=3)
        self.Mixed_5b = InceptionA(192, 32, fid)
        self.Mixed_5c = InceptionA(256, 64, fid)
        self.Mixed_5d = InceptionA(288, 64, fid)
        self.Mixed_6a = InceptionB(288)
        self.Mixed_6b = InceptionC(768, 128, fid)
        self.Mixed_6c = InceptionC(768, 160, fid)
        self.Mixed_6d = InceptionC(768, 160, fid)
        self.Mixed_6e = InceptionC(768, 192, fid)
        self.Mixed_7a = InceptionD(768)
        self.Mixed_7b = InceptionE(1280, fid)
        self.Mixed_7c = InceptionE(2048, fid, max_pool=fid)
        self.fc = nn.Linear(2048, num_classes)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Images (B, 3, H, W) RGB in [0, 1], resized to 299² → pool3 features (B, 2048)."""
        x = F.interpolate(images, size=(299, 299), mode="bilinear", align_corners=False)  # (B, 3, 299, 299)
        x = 2 * x - 1                                                    # [0, 1] → [-1, 1]
        x = self.Conv2d_2b_3x3(self.Conv2d_2a_3x3(self.Conv2d_1a_3x3(x)))  # (B, 64, 147, 147)
        x = F.max_pool2d(x, 3, stride=2)                                 # (B, 64, 73, 73)
        x = self.Conv2d_4a_3x3(self.Conv2d_3b_1x1(x))                    # (B, 192, 71, 71)
        x = F.max_pool2d(x, 3, stride=2)                                 # (B, 192, 35, 35)
        x = self.Mixed_5d(self.Mixed_5c(self.Mixed_5b(x)))               # (B, 288, 35, 35)
        x = self.Mixed_6a(x)                                             # (B, 768, 17, 17)
        x = self.Mixed_6e(self.Mixed_6d(self.Mixed_6c(self.Mixed_6b(x))))  # (B, 768, 17, 17)
        x = self.Mixed_7c(self.Mixed_7b(self.Mixed_7a(x)))               # (B, 2048, 8, 8)
        return x.mean(dim=(2, 3))                                        # (B, 2048)


def load_inception(path: str | Path, fid_variant: bool = True) -> InceptionV3Features:
    """Inception-v3 features from a local state-dict file (FID or torchvision weights; the
    auxiliary classifier of the latter is ignored). Nothing is downloaded."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no Inception-v3 weights file there (FID needs the "
                              "standard pt_inception-2015-12-05 weights; nothing is downloaded)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same message
        raise CheckpointError(f"{path}: not a readable PyTorch state dict ({exc})") from None
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    state = {k: v for k, v in state.items() if not k.startswith("AuxLogits.")}
    n_classes = state["fc.weight"].shape[0] if "fc.weight" in state else 1008
    model = InceptionV3Features(fid_variant, n_classes)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{path}: not Inception-v3 weights (missing {len(missing)} "
                              f"tensors, e.g. {missing[:2]}; unexpected {unexpected[:2]})")
    return model.eval()

"""Image-prompt encoders: image (B, H, W, 3) uint8 → condition tokens (B, P, D).

* :class:`PatchImageEncoder` (default): a small strided-convolution encoder trained jointly with
  the flow on the rendered front views. Needs no download; this is what dg3dlab's checkpoints use.
* :class:`DinoV2Encoder`: the paper's DINOv2 ViT, frozen, built from a weights file the user
  already has (the official ``dinov2_vit{s,b,l}14[_reg4]_pretrain.pth`` state dicts). Nothing is
  downloaded; :func:`load_dinov2` infers the size from the tensors' shapes.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from dg3dlab.core.errors import CheckpointError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def to_float_image(images: torch.Tensor, size: int) -> torch.Tensor:
    """(B, H, W, 3) uint8 (or (B, 3, H, W) float in [0, 1]) → (B, 3, size, size) float in [0, 1]."""
    if images.dtype == torch.uint8:
        images = images.permute(0, 3, 1, 2).float() / 255.0              # (B, 3, H, W)
    if images.shape[-1] != size or images.shape[-2] != size:
        images = F.interpolate(images, size=(size, size), mode="bilinear", antialias=True,
                               align_corners=False)                       # (B, 3, S, S)
    return images


class PatchImageEncoder(nn.Module):
    """Three stride-2 convolutions → (size/8)² patch tokens of width ``dim`` + learned positions."""

    def __init__(self, dim: int = 128, image_size: int = 64):
        super().__init__()
        if image_size % 8:
            raise ValueError("image_size must be a multiple of 8")
        self.dim, self.image_size = dim, image_size
        self.convs = nn.Sequential(
            nn.Conv2d(3, 32, 4, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(32, 64, 4, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(64, dim, 4, stride=2, padding=1))
        self.positions = nn.Parameter(torch.zeros(1, (image_size // 8) ** 2, dim))
        nn.init.normal_(self.positions, std=0.02)
        self.norm = nn.LayerNorm(dim)

    @property
    def pixel_dim(self) -> int:
        """Width of :meth:`pixel_features`: the image and every convolution's output, stacked."""
        return 3 + sum(m.out_channels for m in self.convs if isinstance(m, nn.Conv2d))

    def feature_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The image and each convolution's output: (B, 3, S, S), (B, 32, S/2, S/2),
        (B, 64, S/4, S/4), (B, D, S/8, S/8)."""
        x = to_float_image(images, self.image_size) * 2 - 1               # (B, 3, S, S)
        maps = [x]
        for layer in self.convs:
            x = layer(x)
            if isinstance(layer, nn.Conv2d):
                maps.append(x)
        return maps

    def tokens(self, maps: list[torch.Tensor]) -> torch.Tensor:
        """Patch tokens for cross-attention from :meth:`feature_maps` → (B, P, D)."""
        x = maps[-1].flatten(2).transpose(1, 2) + self.positions         # (B, P, D)
        return self.norm(x)                                               # (B, P, D)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 (or (B, 3, H, W) float in [0, 1]) → patch tokens (B, P, D),
        P = (image_size / 8)²."""
        return self.tokens(self.feature_maps(images))                     # (B, P, D)

    @staticmethod
    def pixel_features(maps: list[torch.Tensor], uv: torch.Tensor) -> torch.Tensor:
        """Every map sampled (bilinear) where the points project: uv (B, M, 2) in grid_sample's
        [-1, 1] convention (x right, y down) → (B, M, pixel_dim). Outside the frame: zeros."""
        grid = uv[:, :, None, :].to(maps[0].dtype)                        # (B, M, 1, 2)
        parts = [F.grid_sample(m, grid, mode="bilinear", padding_mode="zeros",
                               align_corners=False)[..., 0] for m in maps]  # k × (B, C_k, M)
        return torch.cat(parts, dim=1).transpose(1, 2)                    # (B, M, pixel_dim)


def project_to_image(points: torch.Tensor, camera) -> torch.Tensor:
    """World points (B, M, 3) → where they fall in ``camera``'s image, (B, M, 2) in
    ``F.grid_sample``'s normalised coordinates (−1 / +1 = the outer edges of the first / last
    pixel; x = column, y = row). Same geometry as :meth:`dg3dlab.geometry.render.Camera.project`,
    independent of the image's resolution. Points behind the camera map outside the frame."""
    rotation = torch.as_tensor(camera.rotation(), dtype=points.dtype, device=points.device)
    position = torch.as_tensor(camera.position, dtype=points.dtype, device=points.device)
    p = (points - position) @ rotation.T                                  # (B, M, 3) camera frame
    if camera.projection == "perspective":
        focal_over_size = camera.focal_px() / camera.resolution           # f / S
        depth = p[..., 2:].clamp_min(1e-6)
        uv = 2 * focal_over_size * p[..., :2] / depth                     # (B, M, 2)
        return torch.where(p[..., 2:] > 0, uv, torch.full_like(uv, 2.0))  # behind: outside
    return 2 * p[..., :2] / camera.ortho_extent                           # (B, M, 2)


# ------------------------------------------------------------------ DINOv2 (frozen, local weights)

class _DinoBlock(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = nn.Module()
        self.attn.qkv = nn.Linear(dim, 3 * dim)
        self.attn.proj = nn.Linear(dim, dim)
        self.ls1 = nn.Module()
        self.ls1.gamma = nn.Parameter(torch.ones(dim))
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = nn.Module()
        self.mlp.fc1 = nn.Linear(dim, 4 * dim)
        self.mlp.fc2 = nn.Linear(4 * dim, dim)
        self.ls2 = nn.Module()
        self.ls2.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape                                                 # (B, T, D)
        qkv = self.attn.qkv(self.norm1(x)).view(b, n, 3, self.heads, -1)  # (B, T, 3, H, d)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)                              # 3 × (B, H, T, d)
        a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, d)  # (B, T, D)
        x = x + self.ls1.gamma * self.attn.proj(a)                        # (B, T, D)
        h = self.mlp.fc2(F.gelu(self.mlp.fc1(self.norm2(x))))             # (B, T, D)
        return x + self.ls2.gamma * h                                     # (B, T, D)


class DinoV2Encoder(nn.Module):
    """DINOv2 ViT with the official parameter names; returns the normed [CLS] + patch tokens."""

    def __init__(self, dim: int, depth: int, heads: int, patch: int = 14, grid: int = 37,
                 registers: int = 0, image_size: int = 224):
        super().__init__()
        self.patch, self.image_size, self.registers = patch, image_size, registers
        self.dim = dim
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + grid * grid, dim))
        self.mask_token = nn.Parameter(torch.zeros(1, dim))
        if registers:
            self.register_tokens = nn.Parameter(torch.zeros(1, registers, dim))
        self.patch_embed = nn.Module()
        self.patch_embed.proj = nn.Conv2d(3, dim, patch, stride=patch)
        self.blocks = nn.ModuleList(_DinoBlock(dim, heads) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def _positions(self, grid: int) -> torch.Tensor:
        cls_pos, patch_pos = self.pos_embed[:, :1], self.pos_embed[:, 1:]
        side = int(round(patch_pos.shape[1] ** 0.5))
        if side != grid:   # bicubic resampling of the position grid, as DINOv2 does
            patch_pos = patch_pos.reshape(1, side, side, -1).permute(0, 3, 1, 2)
            patch_pos = F.interpolate(patch_pos, size=(grid, grid), mode="bicubic",
                                      align_corners=False).permute(0, 2, 3, 1).flatten(1, 2)
        return torch.cat([cls_pos, patch_pos], dim=1)

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 (or (B, 3, H, W) float in [0, 1]), resized to ``image_size`` and
        ImageNet-normalised → normed [CLS] + patch tokens (B, 1 + g², D); registers are dropped."""
        x = to_float_image(images, self.image_size)                       # (B, 3, S, S)
        mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
        x = self.patch_embed.proj((x - mean) / std)                       # (B, D, g, g)
        grid = x.shape[-1]
        x = x.flatten(2).transpose(1, 2)                                  # (B, g², D)
        x = torch.cat([self.cls_token.expand(len(x), -1, -1), x], dim=1)  # (B, 1+g², D)
        x = x + self._positions(grid)                                     # (B, 1+g², D)
        if self.registers:
            x = torch.cat([x[:, :1], self.register_tokens.expand(len(x), -1, -1), x[:, 1:]], 1)
        for block in self.blocks:
            x = block(x)                                                  # (B, T, D)
        x = self.norm(x)                                                  # (B, T, D)
        return torch.cat([x[:, :1], x[:, 1 + self.registers:]], dim=1)    # (B, 1+g², D)


def load_dinov2(path: str | Path, image_size: int = 224) -> DinoV2Encoder:
    """A frozen :class:`DinoV2Encoder` from an official DINOv2 state-dict file (no download).

    Width, depth, patch size, position grid and register count are read from the tensors;
    heads = width / 64 (true of ViT-S/B/L/g). A file that is not such a state dict gives a
    one-line :class:`CheckpointError`.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no DINOv2 weights file here")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise CheckpointError(f"{path}: not a readable torch weights file ({type(exc).__name__})") from None
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    needed = ("patch_embed.proj.weight", "pos_embed", "cls_token")
    if not isinstance(state, dict) or any(k not in state for k in needed):
        raise CheckpointError(f"{path}: not a DINOv2 state dict (missing {', '.join(needed)})")
    if any(".mlp.w12." in k for k in state):
        raise CheckpointError(f"{path}: SwiGLU DINOv2 (ViT-g) is not supported; use ViT-S/B/L")
    dim, _, patch, _ = state["patch_embed.proj.weight"].shape
    depth = 1 + max(int(k.split(".")[1]) for k in state if k.startswith("blocks."))
    grid = int(round((state["pos_embed"].shape[1] - 1) ** 0.5))
    registers = state["register_tokens"].shape[1] if "register_tokens" in state else 0
    model = DinoV2Encoder(dim, depth, dim // 64, patch, grid, registers,
                          image_size=image_size - image_size % patch)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or [k for k in unexpected if k != "mask_token"]:
        raise CheckpointError(f"{path}: DINOv2 weights do not fit (missing {missing[:3]}, "
                              f"unexpected {unexpected[:3]})")
    return model.eval().requires_grad_(False)

"""Does a refiner use its image prompt? Three measurements on the held-out pairs.

    .venv/bin/python research/image_prompt_use.py [--refiner REFINER] [--vae VAE] [--data PAIRS]

1. The refined latent's error ‖z − z1‖² / ‖z0 − z1‖² with the true prompt, another shape's
   prompt, a blank (white) prompt, and the true prompt with guidance 3: a refiner that reads the
   image gets worse with the wrong or blank one.
2. The adaLN gates of every DiT block (mean |gate| over random times): a cross-attention gate near
   zero next to large self-attention / FFN gates means the network switched its condition off.
3. How much the image tokens vary from image to image, against their overall spread: tokens that
   hardly change with the image carry nothing the flow could use.
"""

import argparse

import torch
import torch.nn.functional as F

from dg3dlab.refiner.dit import timestep_features
from dg3dlab.refiner.latents import LatentPairs, encode_pairs
from dg3dlab.refiner.model import Refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.sampling import sample_latents
from dg3dlab.vae.train import build_vae_from_checkpoint


@torch.no_grad()
def flow_states(lp: LatentPairs, refiner: Refiner) -> dict[str, torch.Tensor]:
    """Every pair of ``lp`` as flow states, as training sees them: z0 (coarse, anchor offset 0),
    z1 (fine, offset fine − coarse query point), the prompts and the coarse anchors."""
    anchors = torch.from_numpy(lp.coarse_queries)                                # (B, M, 3)
    return {"z0": refiner.to_state(torch.from_numpy(lp.z0)),                     # (B, M, C[+3])
            "z1": refiner.to_state(torch.from_numpy(lp.z1),
                                   torch.from_numpy(lp.fine_queries) - anchors),  # (B, M, C[+3])
            "images": torch.from_numpy(lp.images), "anchors": anchors}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--refiner", default="data_samples/checkpoints/refiner_classroom.pt",
                        help="refiner checkpoint")
    parser.add_argument("--vae", default="data_samples/checkpoints/vae_classroom.pt", help="VAE checkpoint")
    parser.add_argument("--data", default="runs/pairs-classroom-s0", help="pair folder")
    args = parser.parse_args()

    vae, _ = build_vae_from_checkpoint(args.vae)
    refiner, payload = build_refiner_from_checkpoint(args.refiner, vae)
    cfg = payload["train_config"]
    lp = encode_pairs(vae, args.data, "heldout", cfg["strategy"], seed=cfg["match_seed"], progress=False)
    batch = flow_states(lp, refiner)
    c = refiner.latent_channels   # the token channels of the state (anchor offsets excluded)
    images = batch["images"]
    coarse = float((batch["z0"] - batch["z1"])[..., :c].pow(2).mean())

    def error(prompt, guidance=1.0) -> float:
        z = sample_latents(refiner, batch["z0"], prompt, 10, guidance=guidance, seed=0,
                           anchors=batch["anchors"]).final
        return float((z - batch["z1"])[..., :c].pow(2).mean()) / coarse

    print(f"1. refined latent error / coarse latent error, {len(lp)} held-out pairs")
    for label, prompt, guidance in (("true prompt", images, 1.0),
                                    ("another shape's prompt", torch.roll(images, 1, 0), 1.0),
                                    ("blank (white) prompt", torch.full_like(images, 255), 1.0),
                                    ("true prompt, guidance 3", images, 3.0)):
        print(f"   {label:<24} {error(prompt, guidance):.4f}")

    print("2. mean |gate| per block: self-attention, cross-attention, FFN")
    with torch.no_grad():
        t = torch.rand(64, generator=torch.Generator().manual_seed(0))
        features = timestep_features(t, refiner.dit.time_dim, scale=refiner.dit.time_scale)
        c = refiner.dit.time_mlp(features)                                      # (T, W)
        for i, block in enumerate(refiner.dit.blocks):
            gates = block.modulation(F.silu(c)).chunk(9, dim=-1)[2::3]           # 3 × (T, W)
            print(f"   block {i}: " + "  ".join(f"{float(g.abs().mean()):.3f}" for g in gates))

        prompt = refiner.encode_images(images, batch["anchors"])
    for label, x in (("patch tokens", prompt.tokens), ("pixel-aligned token features", prompt.pixel)):
        if x is not None and len(x) > 1:   # (B, P, D) / (B, M, F); a spread needs two images
            print(f"3. {label}: std across images {float(x.std(0).mean()):.4f}, "
                  f"overall std {float(x.std()):.4f}")


if __name__ == "__main__":
    main()

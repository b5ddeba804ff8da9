"""The digest of the code that computes an ablation row, part of every stored row's key
(:func:`dg3dlab.experiments.ablation.row_identity`): a row stored under another digest is stale."""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

#: The modules whose code decides a row's numbers (paths below dg3dlab/): a change to any
#: (docstrings and comments aside) makes every stored row stale.
CODE = ("refiner/config.py", "refiner/dit.py", "refiner/flow.py", "refiner/image_encoder.py",
        "refiner/latents.py", "refiner/matching.py", "refiner/model.py", "refiner/objectives.py",
        "refiner/sampling.py", "refiner/train.py", "refiner/diffusion.py", "vae/autoencoding.py",
        "vae/model.py", "nn/attention.py", "nn/embedding.py", "geometry/grid.py", "geometry/render.py",
        "geometry/sampling.py", "geometry/sdf.py", "metrics.py", "core/training.py",
        "experiments/ablation.py", "experiments/heldout.py", "experiments/frechet.py")


def code_digest(sources: dict[str, str]) -> str:
    """A digest of Python sources {name: text}: their syntax trees with every docstring dropped
    (comments never reach the tree), so prose edits keep the digest and code edits change it."""
    h = hashlib.sha256()
    for name in sorted(sources):
        tree = ast.parse(sources[name])
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                    and isinstance(getattr(body[0], "value", None), ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
        h.update(name.encode() + ast.dump(tree).encode())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def code_version() -> str:
    """:func:`code_digest` of the code that computes a row (:data:`CODE`)."""
    root = Path(__file__).resolve().parents[1]
    return code_digest({name: (root / name).read_text() for name in CODE if (root / name).exists()})

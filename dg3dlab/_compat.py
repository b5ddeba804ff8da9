"""The module names of dg3dlab 0.1, kept importable for one release.

dg3dlab 0.2 lays the package out by the paper's stages (``vae/``, ``refiner/``, ``experiments/``,
``core/``). Code written against 0.1 (``from dg3dlab.train import train_vae``) keeps working: an
import of an old name gets a module holding the same objects as their new homes, with a
:class:`DeprecationWarning` naming them. The finder answers only the names in :data:`OLD_NAMES`;
``dg3dlab.refiner`` and ``dg3dlab.bench`` are packages now and re-export their old names
themselves. The aliases go in 0.3.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings

#: old module → its new home(s); a module split in two or more lists them all
OLD_NAMES: dict[str, tuple[str, ...]] = {
    "dg3dlab._atomic": ("dg3dlab.core.atomic",),
    "dg3dlab._provenance": ("dg3dlab.core.provenance",),
    "dg3dlab.errors": ("dg3dlab.core.errors",),
    "dg3dlab.hardware": ("dg3dlab.core.hardware",),
    "dg3dlab.distributed": ("dg3dlab.core.distributed",),
    "dg3dlab.checkpoint": ("dg3dlab.core.checkpoint",),
    "dg3dlab.config": ("dg3dlab.data.config",),
    "dg3dlab.train": ("dg3dlab.core.training", "dg3dlab.vae.config", "dg3dlab.vae.train"),
    "dg3dlab.autoencoding": ("dg3dlab.vae.autoencoding",),
    "dg3dlab.evaluate": ("dg3dlab.metrics", "dg3dlab.vae.evaluate"),
    "dg3dlab.matching": ("dg3dlab.refiner.matching",),
    "dg3dlab.flow": ("dg3dlab.refiner.flow",),
    "dg3dlab.latents": ("dg3dlab.refiner.latents",),
    "dg3dlab.toy": ("dg3dlab.refiner.toy",),
    "dg3dlab.refine": ("dg3dlab.refiner.config", "dg3dlab.refiner.sampling",
                       "dg3dlab.refiner.evaluate", "dg3dlab.pipeline"),
    "dg3dlab.frechet": ("dg3dlab.experiments.frechet",),
    "dg3dlab.ablation": ("dg3dlab.experiments.ablation",),
    "dg3dlab.bench_models": ("dg3dlab.bench.models",),
    "dg3dlab.viz.ablation_report": ("dg3dlab.experiments.report",),
    "dg3dlab.models": (),
    "dg3dlab.models.attention": ("dg3dlab.nn.attention",),
    "dg3dlab.models.embedding": ("dg3dlab.nn.embedding",),
    "dg3dlab.models.vae": ("dg3dlab.vae.config", "dg3dlab.vae.model"),
    "dg3dlab.models.dit": ("dg3dlab.refiner.config", "dg3dlab.refiner.dit"),
    "dg3dlab.models.image_encoder": ("dg3dlab.refiner.image_encoder",),
    "dg3dlab.models.inception": ("dg3dlab.experiments.inception",),
}


class _AliasLoader(importlib.abc.Loader):
    def create_module(self, spec):
        return None   # the default: a fresh module object

    def exec_module(self, module) -> None:
        homes = OLD_NAMES[module.__name__]
        if homes:
            warnings.warn(f"{module.__name__} moved to {' / '.join(homes)}; the old name goes in "
                          f"dg3dlab 0.3", DeprecationWarning, stacklevel=2)
        public = []
        for home in homes:
            new = importlib.import_module(home)
            names = {k: v for k, v in vars(new).items() if not k.startswith("__")}
            module.__dict__.update(names)
            public += [k for k in names if not k.startswith("_")]
        module.__all__ = public
        module.__doc__ = f"Deprecated alias of {', '.join(homes) or 'the dg3dlab 0.2 layout'}."


class AliasFinder(importlib.abc.MetaPathFinder):
    """Finds the old module names of :data:`OLD_NAMES`, and nothing else."""

    def find_spec(self, fullname, path=None, target=None):
        """A spec loading the alias for an old name (a package if names sit under it); None otherwise."""
        if fullname not in OLD_NAMES:
            return None
        is_package = any(name.startswith(fullname + ".") for name in OLD_NAMES)
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(), is_package=is_package)


def install() -> None:
    """Put the finder last on ``sys.meta_path`` (once): real modules are always found first."""
    if not any(isinstance(f, AliasFinder) for f in sys.meta_path):
        sys.meta_path.append(AliasFinder())

"""dg3dlab — a classroom-scale workbench for DetailGen3D (generative 3D geometry enhancement
via data-dependent flow).

The package is laid out by the paper's stages. Floors, bottom to top: a module imports only
from its own floor or the ones below it (``tests/test_layout.py`` checks it, function-level
imports included):

  core         one-line user errors, atomic writes, provenance, hardware, processes (DDP),
               checkpoint files, the training loop both stages share
  geometry     mesh I/O + validation, sampling + FPS, exact SDF, grids + marching cubes, rendering
  metrics      Chamfer, F-score, normal consistency, IoU; the rows and tables of every evaluation
  data         procedural shape families, degradations, coarse–fine pairs, samples     (paper §3.3)
  nn           Fourier embeddings and attention blocks
  vae          the VecSet VAE: config, model, training, autoencoding, evaluation       (paper §3.1)
  refiner      matching, objectives (data flow, noise flow, diffusion), DiT, image
               encoder, latents, training, sampling, evaluation                        (paper §3.2)
  experiments  Fréchet distance over renders, the Table 2 ablation suite and report;   (paper §4)
               the out-of-family meshes and the OOD-score calibration
  pipeline     refine a user's mesh: mesh (+ image) → refined mesh in its own frame
  viz          static pictures, 3D views, demo figures
  workbench    the notebooks' model loader
  course       checks of the notebooks' "Try it" answers
  bench        benchmarks of the hot paths against baselines
  cli          the ``dg3dlab`` command

The module names of 0.1 (``dg3dlab.train``, ``dg3dlab.refine`` …) still import, with a
DeprecationWarning, until 0.3 (:mod:`dg3dlab._compat`).
"""

from dg3dlab import _compat

__version__ = "0.2.0"

_compat.install()

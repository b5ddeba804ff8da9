"""dg3dlab — a classroom-scale workbench for DetailGen3D (generative 3D geometry enhancement
via data-dependent flow).

Floors, bottom to top (nothing imports upward):
  geometry  → mesh I/O, sampling, SDF, grids, rendering
  data      → procedural shapes, degradations, coarse–fine pairs
  metrics   → Chamfer, F-score, normal consistency, IoU
  viz, cli  → pictures and the `dg3dlab` command
"""

__version__ = "0.1.0"

"""Benchmarks of the hot paths against baselines measured in the same run (``dg3dlab bench``).

- :mod:`~dg3dlab.bench.common`  — :class:`BenchRow`, :func:`best_of`
- :mod:`~dg3dlab.bench.kernels` — FPS, nearest neighbours, mesh SDF, marching cubes vs their baselines
- :mod:`~dg3dlab.bench.mfu`     — MFU against a matmul peak timed interleaved with the workload
- :mod:`~dg3dlab.bench.models`  — training MFU, decoding, refinement, allocator, thread scaling
- :mod:`~dg3dlab.bench.suite`   — the whole suite, its targets, summary, markdown and plot
"""

from dg3dlab.bench.common import BenchRow, best_of, format_rows
from dg3dlab.bench.kernels import run_bench
from dg3dlab.bench.mfu import MFU_ERROR, interleaved_mfu
from dg3dlab.bench.suite import TARGETS, format_markdown, format_summary, plot_bench, run_full_bench

__all__ = ["BenchRow", "best_of", "format_rows", "run_bench", "MFU_ERROR", "interleaved_mfu", "TARGETS",
           "run_full_bench", "format_summary", "format_markdown", "plot_bench"]

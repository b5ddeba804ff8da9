"""The sub-commands of ``dg3dlab``, one module each, in the order ``dg3dlab --help`` lists them.

Each module defines ``NAME`` and ``HELP`` (its line in ``dg3dlab --help``), ``add_arguments(parser)``
(its options, beside the code that reads them: shared knobs come from :mod:`dg3dlab.cli.options`,
spelled once) and ``run(args) -> int`` (run the stage from parsed arguments through the library,
print the result, return the exit status); ``COMMIT_AT_START = True`` where the run's record keeps
the commit it started from.
"""

from dg3dlab.cli.commands import (ablate, bench, budget, calibrate_ood, compare, curation_table, degrade,
                                  demo, eval_flow, eval_shapes, eval_vae, info, pairs, refine, samples, table2,
                                  train_flow, train_vae)
from dg3dlab.cli.commands.ablate import ablation_config

COMMANDS = (pairs, degrade, compare, curation_table, samples, demo, train_vae, eval_vae, train_flow,
            eval_flow, eval_shapes, ablate, table2, budget, refine, calibrate_ood, bench, info)

__all__ = ["COMMANDS", "ablation_config"]

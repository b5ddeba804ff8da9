"""``python -m dg3dlab.cli`` (as torchrun launches it): the ``dg3dlab`` command."""

import sys

from dg3dlab.cli import main

sys.exit(main())

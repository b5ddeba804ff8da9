"""``python -m dg3dlab.cli`` (as torchrun launches it): the ``dg3dlab`` command."""

import sys

from . import main

sys.exit(main())

"""``python -m jaxcave``: the same as the ``jaxcave`` command."""

import sys

from ._cli import main

sys.exit(main())

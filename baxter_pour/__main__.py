"""``python -m baxter_pour``: the ``baxter-pour`` command line."""

import logging
import sys

from baxter_pour.cli import main

log = logging.getLogger(__name__)

sys.exit(main())

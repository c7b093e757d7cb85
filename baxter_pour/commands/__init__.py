"""The ``baxter-pour`` commands, one module each exposing ``register(subparsers)``
(collected by :mod:`baxter_pour.cli`; their shared option groups are in
:mod:`baxter_pour.options`):

- :mod:`.plan`: ``plan`` (one pour's joint trajectory: JSON, CSV, PNG);
- :mod:`.sim`: ``sim render``;
- :mod:`.status`: ``status`` (a cell's live nodes and the age of its readings);
- :mod:`.scale`: ``scale`` (the CAN scale as a node of a cell);
- :mod:`.loop`: the closed loop: ``cell``, ``trial``, ``learn``, ``campaign``, ``trials``;
- :mod:`.home`: ``home`` (a running cell's arm home) and ``confirm`` (its operator step).

The ``bench`` commands are in :mod:`baxter_pour.bench`.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

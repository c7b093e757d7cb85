"""The real Baxter over zenoh-bridge-ros1: wire format (:mod:`.ros1`), the arm
(:mod:`.arm`) and a fake Baxter speaking the same bytes for tests (:mod:`.fake`)."""

import logging

logger = logging.getLogger(__name__)

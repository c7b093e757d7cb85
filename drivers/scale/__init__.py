"""The CAN scale: frame profile (:mod:`drivers.scale.profile`), driver
(:mod:`drivers.scale.driver`) and the one emulated transmitter
(:mod:`drivers.scale.emulator`)."""

import logging

logger = logging.getLogger(__name__)

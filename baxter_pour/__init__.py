"""baxter-pour: learning to pour a requested mass of liquid with a Baxter robot.

The application package: the cells and their trial service (:mod:`baxter_pour.cell`),
trial execution (:mod:`baxter_pour.trial`), learning campaigns
(:mod:`baxter_pour.campaign`), the trial store (:mod:`baxter_pour.store`) and the
``baxter-pour`` command line (:mod:`baxter_pour.cli`, :mod:`baxter_pour.commands`,
:mod:`baxter_pour.options`); errors derive from :class:`baxter_pour.errors.BaxterPourError`.
The science lives in :mod:`learner`, the motion in :mod:`trajectories`, hardware and the
Zenoh link in :mod:`drivers` and the simulated cell in :mod:`sim`.

Every module logs through ``logging.getLogger(__name__)``; the command line configures
the handlers (``--log-level``, :mod:`baxter_pour.logs`), a library user their own.
"""

import logging
from importlib.metadata import PackageNotFoundError, version

logging.getLogger(__name__).addHandler(logging.NullHandler())

try:
    __version__ = version("baxter-pour")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]

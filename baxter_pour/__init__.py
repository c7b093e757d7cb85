"""baxter-pour: learning to pour a requested mass of liquid with a Baxter robot.

The application package: configuration, the Zenoh link, trial execution, learning
campaigns, the trial store and the ``baxter-pour`` command line. The science lives in
:mod:`learner`, the motion in :mod:`trajectories`, hardware in :mod:`drivers` and the
simulated cell in :mod:`sim`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("baxter-pour")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]

"""Trial recordings (issue 17): every trial's streams in one MCAP file.

- :mod:`~baxter_pour.recording.channels`: the one table of recorded channels (topics,
  schema names, JSON schemas, message dicts).
- :mod:`~baxter_pour.recording.observer`: :class:`TrialObserver`, what the executor and
  its cell tell about a trial, and :class:`Observers`, a fan-out.
- :mod:`~baxter_pour.recording.writer`: :class:`RecordingConfig` and
  :class:`TrialRecorder`, the observer that writes a file off the control path.
- :mod:`~baxter_pour.recording.reader`: :func:`read_recording`.
"""

from baxter_pour.recording.channels import CHANNELS, Channel
from baxter_pour.recording.observer import Observers, TrialObserver
from baxter_pour.recording.reader import Recording, read_recording
from baxter_pour.recording.writer import DEFAULT_MAX_BYTES, RecordingConfig, TrialRecorder

__all__ = ["CHANNELS", "DEFAULT_MAX_BYTES", "Channel", "Observers", "Recording",
           "RecordingConfig", "TrialObserver", "TrialRecorder", "read_recording"]

"""The turntable as a device: its sources (a CiA 402 drive through canopen, an index pulse
with a constant speed, the link state, the simulated table), the emulated drive, and the
node publishing ``pour/<cell>/turntable/state``."""

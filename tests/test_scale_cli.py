"""``baxter-pour scale``: the documented emulated example reads weights, one channel for
the emulator and the driver."""

from __future__ import annotations

import re

import pytest

from baxter_pour.cli import build_parser, main
from baxter_pour.commands.scale import scale_config
from drivers.link.session import free_port, loopback_endpoint


def test_the_emulated_scale_prints_readings_near_its_load(
        capsys: pytest.CaptureFixture[str]) -> None:
    """docs/sim.md's example (shorter): non-stale readings of the emulated 120 g."""
    assert main(["scale", "--interface", "virtual", "--emulate", "120", "--cell", "sim1",
                 "--duration", "1", "--listen", loopback_endpoint(free_port())]) == 0
    out = capsys.readouterr().out
    states = re.findall(r"^scale: (\w+) ([-\d.]+) g", out, flags=re.M)
    assert states, out
    assert all(state != "stale" for state, _ in states), out
    state, grams = states[-1]
    assert state == "ok", out
    assert abs(float(grams) - 120.0) < 0.5, out
    published = re.search(r"published (\d+) readings", out)
    assert published is not None, out
    assert int(published.group(1)) >= 10, out


def test_emulator_and_driver_share_one_channel() -> None:
    for extra, channel in (([], None), (["--channel", "bench-x"], "bench-x")):
        args = build_parser().parse_args(["scale", "--interface", "virtual", "--emulate", "5",
                                          "--cell", "c", *extra])
        driver, transmitter = scale_config(args)
        assert transmitter is not None
        assert driver.channel == transmitter.can_channel
        assert driver.interface == "virtual"
        if channel is not None:
            assert driver.channel == channel


def test_emulate_needs_the_virtual_interface(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scale", "--interface", "socketcan", "--emulate", "5", "--cell", "c",
                 "--duration", "0"]) == 2
    assert "--emulate needs --interface virtual" in capsys.readouterr().err

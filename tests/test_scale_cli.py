"""``baxter-pour scale``: the documented emulated example reads weights, one channel for
the emulator and the driver."""

from __future__ import annotations

import re

import pytest

from baxter_pour.cli import build_parser, main
from baxter_pour.commands.scale import scale_config
from drivers.link.session import free_port, loopback_endpoint
from drivers.scale.eds import PC6D_EDS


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


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--node-id", "0"], "--node-id 0: a CANopen node id is 1..127"),
        (["--node-id", "x"], "--node-id 'x': not an integer"),
        (["--period", "-1"], "--period -1.0: must be > 0 s"),
    ],
)
def test_bad_scale_flags_are_usage_errors(argv: list[str], needle: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["scale", "--cell", "c", "--duration", "0", *argv])
    assert info.value.code == 2
    assert needle in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--eds", "/nonexistent.eds"], "/nonexistent.eds' is not a file"),
        (["--interface", "virtual", "--emulate", "5", "--eds", str(PC6D_EDS)],
         "lacks 0x2106sub0"),
        (["--interface", "virtual", "--emulate", "5", "--period", "0.5001"],
         "not a whole number of ms"),
    ],
)
def test_bad_scale_options_name_the_value(argv: list[str], needle: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Each bad flag is a usage error naming the value (the PC6D's EDS describes a real
    device: the emulator does not serve it, it lacks the emulator's own objects)."""
    assert main(["scale", "--cell", "c", "--duration", "0", *argv]) == 2
    assert needle in capsys.readouterr().err


def test_the_default_period_is_a_pc6d_out_of_the_box() -> None:
    """Issue 14: a 20 ms period makes a 20 Hz device stale after 60 ms."""
    args = build_parser().parse_args(["scale", "--cell", "c"])
    driver, transmitter = scale_config(args)
    assert transmitter is None
    assert driver.period_s == 0.05
    assert driver.profile.node_id == 1

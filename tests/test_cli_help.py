"""``--help`` everywhere: one formatter, every default shown, units, no reST markup; usage
errors reported by the subcommand they belong to, exit 2."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator

import pytest

from baxter_pour import options
from baxter_pour.cli import EXIT_CODE_MEANINGS, build_parser, main
from baxter_pour.errors import ExitCode

_TILT = ["--t-f", "1.0", "--rate-f", "0.8", "--t-s", "1.0", "--t-r", "1.0", "--rate-r", "0.8"]


def _parsers() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    def walk(p: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
        yield p.prog, p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    yield from walk(sub)

    yield from walk(build_parser())


PARSERS = dict(_parsers())


def _shown(default: object) -> list[str]:
    """Ways a default may be written in a help text."""
    if isinstance(default, float):
        return [f"{default:g}", str(default)]
    if isinstance(default, list | tuple):
        return [",".join(options.format_default(v) for v in default)]
    return [str(default)]


def _option_help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The rendered help of one option, whitespace collapsed."""
    fmt = parser._get_formatter()
    fmt.add_argument(action)
    return " ".join(fmt.format_help().split())


def test_the_walk_sees_every_command() -> None:
    assert {"baxter-pour plan", "baxter-pour sim render", "baxter-pour bench learner",
            "baxter-pour trial", "baxter-pour learn"} <= set(PARSERS)


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_help_uses_one_formatter_and_shows_every_default(prog: str) -> None:
    parser = PARSERS[prog]
    assert parser.formatter_class is options.HelpFormatter, prog
    missing = []
    for action in parser._actions:
        default = action.default
        if (not action.option_strings or default is None or default is argparse.SUPPRESS
                or isinstance(default, bool)):
            continue
        text = _option_help(parser, action)
        if "default" not in text or not any(s in text for s in _shown(default)):
            missing.append(f"{max(action.option_strings, key=len)} (default {default!r}): "
                           f"{text}")
    assert not missing, f"{prog}: --help hides defaults:\n" + "\n".join(missing)


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_help_has_no_rest_markup(prog: str) -> None:
    text = PARSERS[prog].format_help()
    assert "``" not in text, f"{prog} --help shows reST markup"
    assert not re.search(r":(func|class|mod|data):", text), prog


_S = r"\bs\b|seconds?\b"
#: Options whose help must name a unit (the number means nothing without it): a regex.
UNITS = {
    ("baxter-pour plan", "--rate-hz"): r"\bHz\b",
    ("baxter-pour sim render", "--fps"): r"\bHz\b",
    ("baxter-pour sim render", "--width"): r"\bpx\b",
    ("baxter-pour scale", "--period"): _S,
    ("baxter-pour scale", "--emulate"): r"\bg\b",
    ("baxter-pour scale", "--duration"): _S,
    ("baxter-pour bench plan", "--rate-hz"): r"\bHz\b",
    ("baxter-pour bench link", "--duration"): _S,
    ("baxter-pour bench link", "--rates"): r"\bHz\b",
    ("baxter-pour status", "--timeout"): _S,
    ("baxter-pour trial", "--connect-timeout"): _S,
}


@pytest.mark.parametrize(("prog", "flag"), sorted(UNITS))
def test_help_names_units(prog: str, flag: str) -> None:
    parser = PARSERS[prog]
    action = next(a for a in parser._actions if flag in a.option_strings)
    assert re.search(UNITS[prog, flag], _option_help(parser, action)), (prog, flag)


def test_top_level_help_lists_the_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    assert set(EXIT_CODE_MEANINGS) == set(ExitCode)
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for code, text in EXIT_CODE_MEANINGS.items():
        assert f"{int(code)}  {text}" in out


@pytest.mark.parametrize("argv", [
    ["trial", "--cell", "c", *_TILT[:1], "nan", *_TILT[2:]],
    ["trial", "--cell", "c", *_TILT[:1], "-1", *_TILT[2:]],
    ["plan", "--t-f", "inf", "--out", "x"],
    ["plan", "--rate-r", "5", "--out", "x"],
    ["sim", "render", "--t-s", "fast", "--out", "x"],
    ["bench", "plan", "--t-f", "nan"],
    ["bench", "trial", "--t-f", "-1"],
])
def test_bad_tilt_values_are_one_usage_error_naming_the_option(
        argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """NaN, negative, out of range or not a number: the same error everywhere, exit 2,
    before anything is planned or moved."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == ExitCode.USAGE
    err = capsys.readouterr().err
    flag = next(w for w in argv if w.startswith("--") and w not in ("--cell", "--out"))
    prog = "baxter-pour " + " ".join(w for w in argv[:2] if not w.startswith("-"))
    assert f"{prog}: error: argument {flag}: " in err, err
    assert f"usage: {prog}" in err


@pytest.mark.parametrize("argv", [
    ["status", "--cell", "c", "--connect", "foo"],
    ["trial", "--cell", "c", *_TILT, "--connect", "tcp/127.0.0.1"],
    ["learn", "--target", "100", "--connect", "127.0.0.1:7460"],
    ["cell", "--sim", "--listen", "tcp/127.0.0.1:99999"],
])
def test_a_bad_endpoint_says_what_an_endpoint_looks_like(
        argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "is not a Zenoh endpoint: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7460" in err
    assert "lab_profile" not in err


def test_an_endpoint_off_this_host_is_a_clear_usage_error(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["status", "--cell", "c", "--connect", "tcp/10.1.2.3:7460"]) == 2
    err = capsys.readouterr().err
    assert "--connect tcp/10.1.2.3:7460 is not on this host" in err
    assert "lab_profile" not in err


@pytest.mark.parametrize(("argv", "prog"), [
    (["trial", "--bogus"], "baxter-pour trial"),
    (["plan", "--out", "x", "--bogus", "1"], "baxter-pour plan"),
    (["bench", "plan", "--bogus"], "baxter-pour bench plan"),
    (["sim", "render", "--out", "x", "--bogus"], "baxter-pour sim render"),
    (["status", "--cell", "c", "--params", "1"], "baxter-pour status"),
])
def test_unknown_options_print_the_subcommands_usage(
        argv: list[str], prog: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == ExitCode.USAGE
    err = capsys.readouterr().err
    assert err.startswith(f"usage: {prog} "), err
    assert f"{prog}: error:" in err

# SPDX-License-Identifier: GPL-3.0-or-later
"""failure_message: bad input says its own fix; a bug gets its type, text and traceback."""

from model_runtime.errors import S2AGInputError, failure_message


def _raised(exc):
    try:
        raise exc
    except Exception as caught:
        return caught


def test_bad_input_is_its_own_message(capsys):
    assert failure_message(_raised(S2AGInputError("give the text")), "x ({})") == "give the text"
    assert failure_message(_raised(KeyError("k")), expected=(KeyError,)) == "'k'"
    assert capsys.readouterr().err == ""


def test_a_bug_is_named_and_its_traceback_printed(capsys):
    message = failure_message(_raised(ZeroDivisionError("oops {}")), "generation failed ({})")
    assert message == "generation failed (ZeroDivisionError: oops {})"
    assert "Traceback" in capsys.readouterr().err
    assert failure_message(_raised(RuntimeError("r"))) == "RuntimeError: r"

"""The shared command-line number types: values they accept, and one-line errors for the rest."""

from __future__ import annotations

import argparse

import pytest

from chore_eval.common.argtypes import count, counts, positive


def test_accepted_values_keep_their_type():
    assert positive(int)("3") == 3 and isinstance(positive(int)("3"), int)
    assert positive(float)("2.2") == 2.2
    assert count("0") == 0
    assert counts(3)("10000,49000,50000") == (10000, 49000, 50000)


@pytest.mark.parametrize(("parse", "text", "message"), [
    (positive(int), "0", "expected a positive whole number, got '0'"),
    (positive(int), "1.5", "expected a positive whole number, got '1.5'"),
    (positive(float), "nan", "expected a positive number, got 'nan'"),
    (positive(float), "-1", "expected a positive number, got '-1'"),
    (count, "-1", "expected a whole number >= 0, got '-1'"),
    (count, "x", "expected a whole number >= 0, got 'x'"),
    (counts(3, "step counts"), "1,2", "expected 3 comma-separated step counts (>= 0), got '1,2'"),
    (counts(3), "1,-2,3", "expected 3 comma-separated counts (>= 0), got '1,-2,3'"),
    (counts(3), "1,a,3", "expected 3 comma-separated counts (>= 0), got '1,a,3'"),
])
def test_bad_values_are_one_line(parse, text, message):
    with pytest.raises(argparse.ArgumentTypeError) as caught:
        parse(text)
    assert str(caught.value) == message


def test_a_parser_reports_the_option(capsys):
    parser = argparse.ArgumentParser(prog="tool")
    parser.add_argument("--steps", type=counts(3, "step counts"))
    with pytest.raises(SystemExit):
        parser.parse_args(["--steps", "1,2"])
    err = capsys.readouterr().err
    assert "argument --steps: expected 3 comma-separated step counts (>= 0), got '1,2'" in err

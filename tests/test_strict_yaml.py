"""Strict YAML reading: a key given twice names both lines, 1e-3 is a number, unreadable files name the file.

The texts are written by hand in the tests; the line numbers are counted in them, not taken from the
parser.
"""
from __future__ import annotations

import pytest

from forcectl.util import yamlio


class Refused(Exception):
    pass


def _load(text):
    return yamlio.load(text, "s.yaml", Refused)


def test_a_duplicate_key_names_the_key_and_both_lines():
    text = "plant:\n  h: 0.001\n  baumgarte: 20\n  h: 0.002\n"  # h on lines 2 and 4
    with pytest.raises(Refused) as e:
        _load(text)
    assert str(e.value) == "s.yaml: key 'h' given twice: on line 2 and on line 4"


def test_a_duplicate_top_level_key_after_other_keys_and_in_a_flow_mapping():
    with pytest.raises(Refused, match=r"^s\.yaml: key 'a' given twice: on line 1 and on line 3$"):
        _load("a: 1\nb: 2\na: 3\n")
    with pytest.raises(Refused, match=r"^s\.yaml: key 2 given twice: on line 1 and on line 1$"):
        _load("{1: x, 2: y, 2: z}\n")


def test_the_same_key_in_two_mappings_and_a_merge_key_are_not_duplicates():
    assert _load("a: {x: 1}\nb: {x: 2}\n") == {"a": {"x": 1}, "b": {"x": 2}}
    assert _load("base: &b {x: 1, y: 2}\nc:\n  <<: *b\n  z: 3\n") == {
        "base": {"x": 1, "y": 2}, "c": {"x": 1, "y": 2, "z": 3}}
    assert _load("a:\n  - {k: 1}\n  - {k: 2}\n") == {"a": [{"k": 1}, {"k": 2}]}


def test_a_duplicate_after_an_unhashable_key_is_still_named():
    with pytest.raises(Refused, match=r"^s\.yaml: key 'a' given twice: on line 3 and on line 4$"):
        _load("? [1, 2]\n: x\na: 1\na: 2\n")


def test_an_unhashable_key_is_a_yaml_error_not_a_crash():
    with pytest.raises(Refused, match=r"(?s)^s\.yaml: not valid YAML: .*found unhashable key"):
        _load("? [1, 2]\n: x\n")


def test_exponent_notation_is_a_float_and_other_strings_stay_strings():
    assert _load("a: 1e-3\nb: 2E5\nc: -3e+2\nd: 1_0.5e1\ne: 1.5e3\n") == {
        "a": 0.001, "b": 200000.0, "c": -300.0, "d": 105.0, "e": 1500.0}
    assert _load("a: e5\nb: 1e\nc: x1e3\n") == {"a": "e5", "b": "1e", "c": "x1e3"}
    assert _load("a: 1.0\nb: 3\n") == {"a": 1.0, "b": 3}


def test_syntax_errors_and_unbuildable_values_name_the_source():
    with pytest.raises(Refused, match=r"^s\.yaml: not valid YAML: "):
        _load("a: [1, 2\n")
    with pytest.raises(Refused, match=r"^s\.yaml: not valid YAML: "):
        _load("a: 2001-02-30\n")  # a date that does not exist


def test_read_text_of_utf8_binary_non_utf8_missing_and_folder(tmp_path):
    f = tmp_path / "r.yaml"
    f.write_bytes("name: Gudiño\n".encode())
    assert yamlio.read_text(f, "robot", Refused) == "name: Gudiño\n"
    f.write_bytes(b"a: 1\x00\n")
    with pytest.raises(Refused) as e:
        yamlio.read_text(str(f), "robot", Refused)
    assert str(e.value) == f"{f}: not a robot file (binary content)"
    f.write_bytes(b"a: \xff\n")
    with pytest.raises(Refused) as e:
        yamlio.read_text(f, "robot", Refused)
    assert str(e.value) == f"{f}: not a robot file (not UTF-8 text: invalid start byte at byte 3)"
    with pytest.raises(Refused) as e:
        yamlio.read_text(tmp_path / "none.yaml", "scenario", Refused)
    assert str(e.value) == f"cannot read the scenario file {tmp_path / 'none.yaml'}: No such file or directory"
    with pytest.raises(Refused) as e:
        yamlio.read_text(tmp_path, "scenario", Refused)
    assert str(e.value) == f"{tmp_path}: is a folder, not a scenario file"

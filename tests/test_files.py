"""The shared file helpers: JSON-lines records cut by a crash, atomic byte writes."""

from __future__ import annotations

import json

import pytest

from uaf_mini.utils.files import DamagedFileError, read_jsonl, write_bytes_atomic


def _jsonl(path, *lines: str):
    path.write_text("".join(line + "\n" for line in lines))
    return path


def test_read_jsonl_reads_records_in_order_and_skips_blank_lines(tmp_path):
    path = _jsonl(tmp_path / "a.jsonl", json.dumps({"k": 1}), "", "   ", json.dumps({"k": 2}))
    assert read_jsonl(path) == [{"k": 1}, {"k": 2}]
    assert read_jsonl(tmp_path / "absent.jsonl") == []


def test_read_jsonl_names_the_file_and_line_of_a_damaged_record(tmp_path):
    path = _jsonl(tmp_path / "a.jsonl", json.dumps({"k": 1}), '{"k": 2, "cut', json.dumps({"k": 3}))
    with pytest.raises(DamagedFileError, match=r"a\.jsonl: line 2 of 3 is not a whole JSON record; redo it"):
        read_jsonl(path, fix="redo it")
    assert read_jsonl(path, damaged="skip") == [{"k": 1}, {"k": 3}]
    assert read_jsonl(path, damaged="keep") == [{"k": 1}, None, {"k": 3}]


def test_read_jsonl_counts_a_line_that_is_json_but_no_object_as_damaged(tmp_path):
    path = _jsonl(tmp_path / "a.jsonl", "[1, 2]", "7", json.dumps({"k": 1}))
    assert read_jsonl(path, damaged="keep") == [None, None, {"k": 1}]
    with pytest.raises(DamagedFileError, match="line 1 of 3"):
        read_jsonl(path)


def test_read_jsonl_refuses_an_unknown_policy(tmp_path):
    with pytest.raises(ValueError, match="damaged must be one of raise, skip, keep"):
        read_jsonl(tmp_path / "a.jsonl", damaged="ignore")


def test_write_bytes_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "v.gif"
    write_bytes_atomic(path, b"GIF89a-old")
    write_bytes_atomic(path, b"GIF89a-new")
    assert path.read_bytes() == b"GIF89a-new"
    assert sorted(p.name for p in path.parent.iterdir()) == ["v.gif"]

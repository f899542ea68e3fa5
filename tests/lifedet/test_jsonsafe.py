"""Strict JSON with explicit unbounded values (lifedet.jsonsafe) and the output-vs-input guard
(lifedet.fileio.refuse_overwrite)."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from lifedet import jsonsafe as J
from lifedet.errors import InputError
from lifedet.fileio import refuse_overwrite


def test_infinities_become_strings_and_come_back():
    text = J.dumps({"steps": [2001.0, math.inf], "lo": np.float64(-np.inf), "arr": np.array([1.0, np.inf]),
                    "n": 3, "s": "inf?"})
    data = json.loads(text)  # strict JSON: no Infinity token
    assert "Infinity" not in text
    assert data["steps"] == [2001.0, "inf"] and data["lo"] == "-inf" and data["arr"] == [1.0, "inf"]
    assert J.number(data["steps"][1]) == math.inf and J.number(data["lo"]) == -math.inf
    assert J.number(2) == 2.0 and J.number(None) is None
    assert J.is_unbounded("inf") and J.is_unbounded(math.inf) and not J.is_unbounded(1e308)
    with pytest.raises(ValueError):
        J.number("two")


def test_a_nan_is_an_error_not_an_output():
    with pytest.raises(ValueError, match="NaN"):
        J.dumps({"x": [float("nan")]})


def test_an_output_aimed_at_an_input_is_refused_naming_both_flags(tmp_path):
    pol = tmp_path / "p.npz"
    pol.write_bytes(b"policy")
    link = tmp_path / "link.npz"
    os.symlink(pol, link)
    hard = tmp_path / "hard.npz"
    os.link(pol, hard)
    for out in (pol, link, hard, tmp_path / "." / "p.npz"):
        with pytest.raises(InputError, match=r"-o .* is the same file as POLICY"):
            refuse_overwrite({"-o": out}, {"POLICY": pol})
    with pytest.raises(InputError, match="--json-out and --junit name the same file"):
        refuse_overwrite({"--json-out": tmp_path / "v.xml", "--junit": tmp_path / "v.xml"}, {})
    refuse_overwrite({"-o": tmp_path / "new.html", "--junit": None}, {"POLICY": pol, "SPECS": None})
    assert pol.read_bytes() == b"policy"

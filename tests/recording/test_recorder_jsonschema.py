"""The small JSON Schema validator on hand-built cases."""

from qmhil.recording.jsonschema import BOOL, INT, NUM, arr, obj, validate, vec


def test_accepts_and_rejects():
    s = obj({"t_ns": INT, "p": vec(3), "ok": BOOL, "xs": arr(NUM)})
    assert validate({"t_ns": 1, "p": [0.0, None, 2], "ok": True, "xs": []}, s) == []
    errs = validate({"t_ns": 1.5, "p": [0.0, 1.0], "ok": 1, "xs": ["a"]}, s)
    assert any("$.t_ns" in e for e in errs)
    assert any("$.p" in e and "minItems" in e for e in errs)
    assert any("$.ok" in e for e in errs)
    assert any("$.xs[0]" in e for e in errs)
    assert validate({"t_ns": 1}, s) != []  # required fields


def test_bool_is_not_a_number_and_nan_is_not_valid():
    assert validate(True, NUM) != []
    assert validate(float("nan"), NUM) != []
    assert validate(None, NUM) == []
    assert validate(3, {"type": "integer", "minimum": 0, "maximum": 2}) != []

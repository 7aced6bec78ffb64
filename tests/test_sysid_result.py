"""The typed identification result: shipped schema, strict reading, round trip."""

from __future__ import annotations

import json

import pytest

from samara_cli.errors import FormatError
from samara_cli.sysid import SysidParameters, identify, parse_model
from samara_cli.sysid.result import IdentificationResult, json_schema, shipped_schema, validate
from samara_cli.table import Table


def test_shipped_schema_is_the_generated_one():
    assert shipped_schema() == json.loads(json.dumps(json_schema()))


@pytest.fixture(scope="module")
def regression_doc():
    import numpy as np

    rng = np.random.default_rng(0)
    n = 300
    a = rng.normal(size=n)
    z = -2.0 * a + 0.5 + 0.01 * rng.normal(size=n)
    m = parse_model({"model": {"time": "t"}, "equations": {"z": {"response": "z", "bias": True,
                                                                 "terms": {"Za": {"regressor": "a"}}}}})
    return identify([Table({"t": np.arange(n) * 0.01, "a": a, "z": z})], m, SysidParameters(stepwise=False)).to_dict()


def test_strict_reader(regression_doc):
    validate(regression_doc)
    assert IdentificationResult.from_dict(regression_doc).to_dict() == regression_doc
    with pytest.raises(FormatError, match="schema_version"):
        IdentificationResult.from_dict({**regression_doc, "schema_version": 99})
    with pytest.raises(FormatError, match="unknown key 'estimates'"):
        IdentificationResult.from_dict({**regression_doc, "estimates": {}})
    bad = json.loads(json.dumps(regression_doc))
    del bad["equation_error"]["parameters"]["Za"]["se_corrected"]
    with pytest.raises(FormatError, match="equation_error.parameters.Za.se_corrected: missing"):
        IdentificationResult.from_dict(bad)
    with pytest.raises(FormatError):
        validate(bad)
    bad = json.loads(json.dumps(regression_doc))
    bad["equation_error"]["parameters"]["Za"]["estimate"] = "−2"
    with pytest.raises(FormatError, match="expected a number"):
        IdentificationResult.from_dict(bad)

"""The model file: the shipped default is Eq. 25 with Table 2's structure; errors name the key."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.errors import ConfigError
from samara_cli.sysid.model_file import default_model, load_model, parse_model
from samara_cli.sysid.statespace import structure

TABLE2 = {  # equation -> regressors, from the note's Table 2 / Eq. 25
    "u": ["u", "w", "theta0"], "w": ["omega", "beta0", "theta0"], "omega": ["omega", "beta0"],
    "beta0": ["omega", "theta0"], "beta1c": ["u", "omega", "beta0"],
}


def test_default_is_eq25_table2():
    m = default_model()
    assert m.states == ("u", "w", "omega", "beta0", "beta1c")
    assert m.inputs == ("theta0",) and m.moments == {"theta0": ("theta0_l1", "theta0_l2")}
    assert m.time == "t"
    assert {e.lhs: list(e.regressors) for e in m.equations} == TABLE2
    assert all(e.bias and e.kind == "state" for e in m.equations)
    assert len(m.parameters) == 13
    assert m.columns == {s: f"d_{s}" for s in m.states + m.inputs}
    assert [o.column for o in m.outputs] == [f"d_{s}" for s in m.states]
    # the A and B patterns of Eq. 25
    s = structure(m)
    A, B, C, D = s.matrices(np.ones(13))
    pattern_A = np.array([[1, 1, 0, 0, 0], [0, 0, 1, 1, 0], [0, 0, 1, 1, 0], [0, 0, 1, 0, 0], [1, 0, 1, 1, 0]])
    np.testing.assert_array_equal(A != 0, pattern_A.astype(bool))
    np.testing.assert_array_equal(B[:, 0] != 0, [True, True, False, True, False])
    np.testing.assert_array_equal(C, np.eye(5))
    assert not D.any()


def _doc(extra: str = "") -> dict:
    return tomllib.loads("""
[model]
states = ["x", "y"]
inputs = ["d"]
[equations.x.terms]
a = "x"
b = { regressor = "d", scale = 2.5 }
[equations.y]
bias = true
[equations.y.terms]
k = { regressor = "x", value = -1.0 }
c = "y"
""" + extra)


def test_terms_scale_value_and_structure():
    m = parse_model(_doc())
    assert m.parameters == ("a", "b", "c")
    s = structure(m)
    A, B, C, D = s.matrices(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(A, [[1.0, 0.0], [-1.0, 3.0]])
    np.testing.assert_allclose(B, [[5.0], [0.0]])
    assert s.bias_states == (1,)


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["model"].update(states=["x", "y", "z"]), "key equations"),
    (lambda d: d["equations"]["x"]["terms"].update(q="nope"), "key equations.x.terms.q"),
    (lambda d: d["equations"]["y"]["terms"].update(a={"regressor": "d", "value": 1.0}), "key equations"),
    (lambda d: d["equations"]["x"].update(colour=1), "key equations.x.colour"),
    (lambda d: d["equations"]["x"].update(fixed_zero=["x"]), "key equations.x.fixed_zero"),
    (lambda d: d["equations"]["y"].update(bias="yes"), "key equations.y.bias"),
    (lambda d: d["equations"]["x"]["terms"].update(b={"regressor": "d", "scale": 0}), "key equations.x.terms.b.scale"),
    (lambda d: d["equations"].update(z={"derivative": "x"}), "key equations.z.derivative"),
    (lambda d: d["model"].update(inputs=["x"]), "key model.inputs"),
    (lambda d: d.update(outputs={"x": {"state": "q"}}), "key outputs.x.state"),
    (lambda d: d.update(moments={"x": ["a", "b"]}), "key moments.x"),
    (lambda d: d.update(moments={"d": ["a"]}), "key moments.d"),
])
def test_errors_name_the_key(edit, key):
    d = _doc()
    edit(d)
    with pytest.raises(ConfigError) as e:
        parse_model(d, "m.toml")
    assert e.value.where == key, e.value.one_line()
    assert e.value.path == "m.toml"


def test_response_equations_and_outputs():
    d = tomllib.loads("""
[model]
time = "time"
[columns]
lift = "CL"
[equations.cl]
response = "lift"
bias = true
[equations.cl.terms]
CL_a = { regressor = "alpha", scale = 0.5 }
""")
    m = parse_model(d)
    assert not m.is_state_space and m.outputs == ()
    assert m.column("lift") == "CL" and m.column("alpha") == "alpha"


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_model(tmp_path / "none.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[model\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_model(p)


_values = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=6),
                    st.lists(st.text(max_size=4), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))


@settings(max_examples=150, deadline=None)
@given(section=st.sampled_from(["model", "x", "y", "x.terms", "y.terms"]), key=st.text(min_size=1, max_size=8),
       value=_values)
def test_random_edits_give_config_error_or_a_model(section, key, value):
    """Any value anywhere: a valid model or a ConfigError naming a key, never another exception."""
    d = _doc()
    target = d["model"] if section == "model" else d["equations"][section.split(".")[0]]
    if section.endswith("terms"):
        target = target["terms"]
    target[key] = value
    try:
        parse_model(d, "m.toml")
    except ConfigError as e:
        assert e.where is not None and e.where.startswith("key ")


def test_measurement_keys_sampling_noise_interval():
    m = default_model()
    assert m.sampling == "average" and m.interval == ("t_start", "t_end")
    assert [o.noise for o in m.outputs] == ["differenced"] * 3 + ["white"] * 2
    p = m.with_measurement(sampling="sample", noise="white")
    assert p.sampling == "sample" and all(o.noise == "white" for o in p.outputs)
    assert m.to_dict()["outputs"][0]["noise"] == "differenced" and m.to_dict()["sampling"] == "average"
    base = {"model": {"states": ["x"], "inputs": ["u"]}, "equations": {"x": {"terms": {"a": "x", "b": "u"}}}}
    for section, key, value, where in (("model", "sampling", "mean", "key model.sampling"),
                                       ("model", "interval", ["t0"], "key model.interval")):
        bad = {**base, section: {**base[section], key: value}}
        with pytest.raises(ConfigError) as e:
            parse_model(bad)
        assert where in str(e.value.where) or where in e.value.one_line()
    bad = {**base, "outputs": {"x": {"state": "x", "noise": "pink"}}}
    with pytest.raises(ConfigError, match="noise"):
        parse_model(bad)


def test_dataclasses_are_re_exported_from_the_parser_module():
    """model_file.py (parser/validator) and model_types.py (dataclasses) are one public module."""
    from samara_cli.sysid import model_file as model
    from samara_cli.sysid import model_types

    for name in ("Term", "Equation", "Output", "Model", "model_from_dict", "SAMPLINGS", "NOISES"):
        assert getattr(model, name) is getattr(model_types, name)
    m = default_model()
    assert isinstance(m, model.Model) and model.model_from_dict(m.to_dict()).to_dict() == m.to_dict()

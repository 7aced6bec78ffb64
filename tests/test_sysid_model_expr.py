"""The model file's expression grammar (samara_cli.sysid.model_expr), the general entries of
the model file, SIDPAC's RK2 discretisation and the output-error sensitivities through C, D
and combined entries, fixed initial states, and stacked equation error on shared parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.errors import ConfigError
from samara_cli.sysid.model_expr import ExpressionError, affine, evaluate, parse, unparse

ENV = {"a": 1.7, "b": -0.3, "c": 2.5}


# -- grammar ------------------------------------------------------------------------------------

def _trees(depth: int = 3) -> st.SearchStrategy:
    """(text, reference value) of random expressions, the value computed alongside the text."""
    leaf = st.one_of(
        st.floats(0.01, 100.0, allow_nan=False).map(lambda v: (repr(v), v)),
        st.sampled_from(sorted(ENV)).map(lambda k: (k, ENV[k])),
        st.just(("mean(col)", 2.0)))

    def extend(inner: st.SearchStrategy) -> st.SearchStrategy:
        def binop(op: str):
            f = {"+": lambda x, y: x + y, "-": lambda x, y: x - y, "*": lambda x, y: x * y}[op]
            return st.tuples(inner, inner).map(lambda t: (f"({t[0][0]}) {op} ({t[1][0]})", f(t[0][1], t[1][1])))
        div = st.tuples(inner, inner).filter(lambda t: abs(t[1][1]) > 1e-3).map(
            lambda t: (f"({t[0][0]})/({t[1][0]})", t[0][1] / t[1][1]))
        funcs = st.tuples(st.sampled_from(["sin", "cos"]), inner).map(
            lambda t: (f"{t[0]}({t[1][0]})", getattr(math, t[0])(t[1][1])))
        sq = inner.map(lambda t: (f"sqrt(({t[0]})**2)", abs(t[1])))
        neg = inner.map(lambda t: (f"-({t[0]})", -t[1]))
        return st.one_of(binop("+"), binop("-"), binop("*"), div, funcs, sq, neg)

    return st.recursive(leaf, extend, max_leaves=8)


@settings(max_examples=300, deadline=None)
@given(_trees())
def test_random_expressions_evaluate_as_the_reference(case):
    text, want = case
    assume_finite = math.isfinite(want) and abs(want) < 1e12
    if not assume_finite:
        return
    data = {"col": np.array([1.0, 2.0, 3.0])}
    got = evaluate(text, ENV, data)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
    # the canonical text parses back to the same value
    assert evaluate(unparse(parse(text)), ENV, data) == pytest.approx(got, rel=1e-12, abs=1e-12)


def test_precedence_and_associativity():
    assert evaluate("2 + 3*4", {}) == 14
    assert evaluate("-2**2", {}) == -4
    assert evaluate("2**3**2", {}) == 512
    assert evaluate("8/4/2", {}) == 1
    assert evaluate("2**-1", {}) == 0.5
    assert evaluate("1e-3*2E+2", {}) == pytest.approx(0.2)
    assert evaluate("tan(pi/4)", {}) == pytest.approx(1.0)


@pytest.mark.parametrize("text", [
    "a.b", "__import__('os')", "os.system(1)", "exp(1)", "abs(a)", "a[0]", "a if b else c", "lambda: 1",
    "a == b", "'x'", "a,b", "a b", "(a", "a)", "mean", "sin", "a ** ", "", "1 +", "a; b", "mean(x.y)",
    "open(1)", "eval(1)", "a @ b", "a // b", "a % b", "not a", "2 ^ 3"])
def test_rejected_inputs(text):
    with pytest.raises(ExpressionError):
        parse(text)


@settings(max_examples=100, deadline=None)
@given(st.text(alphabet="ab01+-*/()._ [],'\"=<>!:;@%^&|~", max_size=20))
def test_parser_never_crashes_otherwise(text):
    """Arbitrary text either parses (only grammar characters) or raises ExpressionError."""
    try:
        node = parse(text)
    except ExpressionError:
        return
    try:
        value = evaluate(node, {"a": 1.0, "b": 2.0})
    except ExpressionError as e:   # a name outside the table, a domain error...: named in the message
        assert str(e)
    else:
        assert isinstance(value, float)


def test_evaluation_errors_are_expression_errors():
    for text, env in (("1/0", {}), ("sqrt(-1)", {}), ("q", {}), ("mean(x)", {}), ("10**400", {})):
        with pytest.raises(ExpressionError):
            evaluate(text, env, {"y": np.ones(2)})


def test_affine_forms():
    def isp(n):
        return n.startswith("P")
    form = affine("qSb*(ci3*P1 + ci4*P2) - cos(a0) + 2*P1", isp)
    env = {"qSb": 3.0, "ci3": 0.5, "ci4": 0.25, "a0": 0.1}
    assert set(form) == {"P1", "P2", None}
    assert evaluate(form["P1"], env) == pytest.approx(3.0 * 0.5 + 2)
    assert evaluate(form["P2"], env) == pytest.approx(0.75)
    assert evaluate(form[None], env) == pytest.approx(-math.cos(0.1))
    for bad in ("P1*P2", "1/P1", "sin(P1)", "P1**2", "2**P1"):
        with pytest.raises(ExpressionError):
            affine(bad, isp)


# -- the model file ---------------------------------------------------------------------------------

def _model(extra: dict | None = None):
    from samara_cli.sysid.model_file import parse_model

    doc = {
        "model": {"states": ["x", "y"], "inputs": ["u"], "perturbation": "first", "initial_state": "zero",
                  "discretization": "rk2"},
        "constants": {"k": 2.0, "m": "mean(w)", "km": "k*m"},
        "equations": {
            "x": {"entries": {"x": "km*A - 1", "y": "c1*A + B", "u": "k*D", "1": "bx"}},
            "y": {"entries": {"x": "B", "y": -0.5, "u": "D"}},
        },
        "outputs": {"x": {"state": "x"}, "z": {"column": "z", "entries": {"y": "m*A", "u": "E", "1": "bz"}}},
    }
    doc["constants"]["c1"] = 0.5
    for k, v in (extra or {}).items():
        doc[k] = v
    return parse_model(doc, "m.toml")


def test_entries_share_parameters_and_combine():
    from samara_cli.sysid.prepare_constants import bind_model, record_constants

    m = _model()
    assert m.parameters == ("A", "B", "D", "bx", "E", "bz")
    assert m.inputs == ("u", "1") and m.shared
    assert m.initial_state == "zero" and m.discretization == "rk2" and m.perturbation == "first"
    from types import SimpleNamespace

    rec = SimpleNamespace(n=10, constants=record_constants(m, {"w": np.array([1.0, 5.0])}))
    bm = bind_model(m, [rec])               # type: ignore[list-item]
    from samara_cli.sysid.statespace import structure

    s = structure(bm)
    th = np.array([1.5, -2.0, 0.7, 0.1, 0.3, 0.05])
    A, B, C, D = s.matrices(th)
    km, c1, mm = 6.0, 0.5, 3.0
    np.testing.assert_allclose(A, [[km * 1.5 - 1, c1 * 1.5 - 2.0], [-2.0, -0.5]])
    np.testing.assert_allclose(B, [[2 * 0.7, 0.1], [0.7, 0.0]])
    np.testing.assert_allclose(C, [[1, 0], [0, mm * 1.5]])
    np.testing.assert_allclose(D, [[0, 0], [0.3, 0.05]])
    # the plain-data round trip keeps the new keys
    from samara_cli.sysid.model_types import model_from_dict

    back = model_from_dict(bm.to_dict())
    assert back.to_dict() == bm.to_dict()
    assert back.constants == m.constants and back.initial_state == "zero"


@pytest.mark.parametrize("edit, key", [
    ({"constants": {"k": "mean(w) + j"}}, "key constants.k"),
    ({"constants": {"k": "__import__('os')"}}, "key constants.k"),
    ({"equations": {"x": {"entries": {"x": "A*B"}}}}, "key equations.x.entries.x"),
    ({"equations": {"x": {"entries": {"q": "A"}}}}, "key equations.x.entries.q"),
    ({"model": {"states": ["x"], "initial_state": "sometimes"}}, "key model.initial_state"),
    ({"model": {"states": ["x"], "discretization": "euler"}}, "key model.discretization"),
    ({"model": {"states": ["x"], "perturbation": "trim"}}, "key model.perturbation"),
])
def test_errors_name_the_key(edit, key):
    from samara_cli.sysid.model_file import parse_model

    doc = {"model": {"states": ["x"], "inputs": ["u"]}, "constants": {"k": 1.0},
           "equations": {"x": {"entries": {"x": "k*A"}}}}
    for k, v in edit.items():
        doc[k] = {**doc.get(k, {}), **v} if k != "equations" else v
    with pytest.raises(ConfigError) as e:
        parse_model(doc, "m.toml")
    assert e.value.where == key, e.value.one_line()


# -- discretisation and sensitivities ----------------------------------------------------------------

def test_rk2_sensitivities_through_C_D_and_combined_entries():
    """Output-error sensitivities (oe_problem) of the RK2 model with parameters in several A
    entries, in B, in C and in D, against central differences of the simulation; a fixed
    zero initial state has no sensitivity."""
    from types import SimpleNamespace

    from samara_cli.sysid.oe_problem import SegmentProblem
    from samara_cli.sysid.prepare_constants import bind_model, record_constants
    from samara_cli.sysid.statespace import structure

    m = _model()
    rec = SimpleNamespace(n=10, constants=record_constants(m, {"w": np.array([0.1, 0.3])}))
    s = structure(bind_model(m, [rec]))     # type: ignore[list-item]
    rng = np.random.default_rng(3)
    N = 80
    u = np.column_stack([np.sin(np.arange(N) * 0.2) + 0.1 * rng.normal(size=N), np.ones(N)])
    z = rng.normal(size=(N, 2))
    P = SegmentProblem(s, 0.05, [u], [z], [(0, 0, N)], hold="rk2", initial=[(0.0, 0.0)])
    g = np.array([0.3, -0.8, 0.7, 0.1, 0.3, 0.05])
    loc = P.initial_states(g)
    _, Y, V, sens = P.simulate(g, loc, jac=True)
    assert np.all(sens.Jl == 0.0)
    Jg = np.swapaxes(sens.Jg, 0, 1)[0]                   # (L, q, Kg)
    for k in range(len(g)):
        h = 1e-6 * max(1.0, abs(g[k]))
        gp, gm = g.copy(), g.copy()
        gp[k] += h
        gm[k] -= h
        fd = (P.simulate(gp, loc)[1] - P.simulate(gm, loc)[1])[0] / (2 * h)
        np.testing.assert_allclose(Jg[..., k], fd, rtol=1e-6, atol=1e-8)
    assert np.all(P.simulate(g, loc)[0][0, 0] == 0.0)


def test_stacked_equation_error_against_independent_weighted_least_squares():
    """Two response-like equations sharing a parameter: the stacked estimate is the fixed
    point of weighted least squares with each equation's residual variance as its weight."""
    from samara_cli.sysid import SysidParameters, identify
    from samara_cli.sysid.model_file import parse_model
    from samara_cli.table import Table

    rng = np.random.default_rng(7)
    N = 400
    x1, x2, x3, x4 = rng.normal(size=(4, N))
    z1 = 1.5 * x1 - 0.7 * x2 + 0.05 * rng.normal(size=N)
    z2 = 1.5 * x3 + 0.4 * x4 + 0.4 * rng.normal(size=N)
    table = Table({"t": np.arange(N) * 0.1, "x1": x1, "x2": x2, "x3": x3, "x4": x4, "z1": z1, "z2": z2})
    m = parse_model({"model": {"time": "t"}, "equations": {
        "e1": {"response": "z1", "terms": {"a": "x1", "b": "x2"}},
        "e2": {"response": "z2", "terms": {"a": "x3", "c": "x4"}}}})
    res = identify([table], m, SysidParameters(stepwise=False)).to_dict()["equation_error"]
    X1 = np.column_stack([x1, x2, np.zeros(N)])
    X2 = np.column_stack([x3, np.zeros(N), x4])
    w = np.ones(2)
    for _ in range(200):
        A = np.vstack([X1 / np.sqrt(w[0]), X2 / np.sqrt(w[1])])
        th = np.linalg.lstsq(A, np.concatenate([z1 / np.sqrt(w[0]), z2 / np.sqrt(w[1])]), rcond=None)[0]
        w = np.array([np.sum((z1 - X1 @ th) ** 2) / (N - 2), np.sum((z2 - X2 @ th) ** 2) / (N - 2)])
    cov = np.linalg.inv(X1.T @ X1 / w[0] + X2.T @ X2 / w[1])
    got = [res["parameters"][k]["estimate"] for k in "abc"]
    np.testing.assert_allclose(got, th, rtol=1e-9)
    np.testing.assert_allclose([res["parameters"][k]["se"] for k in "abc"], np.sqrt(np.diag(cov)), rtol=1e-8)
    assert res["equations"]["e1"]["s2"] == pytest.approx(w[0], rel=1e-8)
    # the separate regression of e2 alone would weigh its noisier samples as much as e1's
    assert abs(got[0] - 1.5) < 0.01


def test_constants_come_back_from_model_json_in_an_order_that_evaluates():
    """model.json is written with sorted keys: `Gam` (which names `Ixx`) comes before `Ixx`;
    reading it back puts every constant after the ones it names."""
    from samara_cli.sysid.model_types import constants_in_order

    sorted_keys = {"Gam": "Ixx*Izz - Ixz**2", "Ixx": 5368.4, "Ixz": "0.1*Ixx", "Izz": 10000.0, "k": "Gam/Izz"}
    order = list(constants_in_order(sorted_keys))
    assert order.index("Ixx") < order.index("Ixz") < order.index("Gam") < order.index("k")
    assert order.index("Izz") < order.index("Gam")
    env: dict[str, float] = {}
    for name, v in constants_in_order(sorted_keys).items():
        env[name] = v if isinstance(v, float) else evaluate(parse(v), env)
    assert env["k"] == pytest.approx((5368.4 * 10000.0 - 536.84**2) / 10000.0)

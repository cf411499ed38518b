"""DOF accounting (Table I), user-defined clusters in sympy, the generated built-in kernels,
documentation of the public API, and the ``info`` command."""

from __future__ import annotations

import doctest
import functools
import importlib
import inspect
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import clusterspace as cs
from clusterspace.kinematics import builtins
from clusterspace.kinematics.symbolic import ConvergenceError

SRC = Path(cs.__file__).resolve().parents[1]

# The paper's Table I, as printed: (n, m, p, r) -> (position, orientation, relative, shape).
PAPER_TABLE_I = {
    "2 planar surface rovers/vessels": ((2, 3, 2, 1), (2, 1, 2, 1)),
    "2 aero/hydro-statically stable robots": ((2, 4, 3, 1), (3, 2, 2, 1)),
    "2 aircraft or spacecraft": ((2, 6, 3, 3), (3, 2, 6, 1)),
    "3 planar surface rovers/vessels": ((3, 3, 2, 1), (2, 1, 3, 3)),
    "3 aero/hydro-statically stable robots": ((3, 4, 3, 1), (3, 3, 3, 3)),
    "3 aircraft or spacecraft": ((3, 6, 3, 3), (3, 3, 9, 3)),
    "4 planar surface rovers/vessels": ((4, 3, 2, 1), (2, 1, 4, 5)),
}


# ------------------------------------------------------------------------- DOF
def test_table_i_rows_come_out_of_the_dof_accounting():
    assert {row.cluster_type for row in cs.TABLE_I} == set(PAPER_TABLE_I)
    for row in cs.TABLE_I:
        args, counts = PAPER_TABLE_I[row.cluster_type]
        assert (row.n, row.m, row.p, row.r) == args
        d = cs.dof(*args)
        assert (d.position, d.orientation, d.relative, d.shape) == counts
        assert d.total == row.n * row.m
        # the variables Table I names agree with the counts
        assert (len(row.position), len(row.orientation), len(row.relative),
                len(row.shape)) == counts


def test_dof_general_formula_and_eq5():
    for n in range(2, 30):
        for p, r in ((1, 0), (2, 0), (2, 1), (3, 0), (3, 1), (3, 3)):
            d = cs.dof(n, p + r, p, r)
            assert d.total == n * (p + r)
            eq5 = p * (n - 1) - 3 if (n >= 3 and p == 3) else p * (n - 2) + 1
            assert d.shape == eq5


@pytest.mark.parametrize(
    "args,match",
    [
        ((0,), "n: expected at least 1 robot, got 0"),
        ((-2,), "n: expected at least 1 robot"),
        ((2, 4, 2, 1), r"m: expected m = p \+ r = 3, got 4"),
        ((2, 4, 4, 0), "p: expected 1, 2 or 3 translational DOFs, got 4"),
        ((2, 3, 2, 2), "r: expected 0 to 1 rotational DOFs for p = 2, got 2"),
        ((1, 3, 2, 1), "n: 1 robot"),
        ((2.5,), "n: expected an integer"),
    ],
)
def test_dof_rejects_impossible_input(args, match):
    with pytest.raises(ValueError, match=match):
        cs.dof(*args)


# ------------------------------------------------------------------------- user definitions
def user_line2(**kw):
    x1, y1, t1, x2, y2, t2 = sp.symbols("x1 y1 theta1 x2 y2 theta2")
    thc = sp.atan2(y1 - y2, x1 - x2)
    xc, yc, tc, f1, f2, d = sp.symbols("xc yc thc phi1 phi2 d")
    inverse = {
        x1: xc + d * sp.cos(tc), y1: yc + d * sp.sin(tc), t1: tc + f1,
        x2: xc - d * sp.cos(tc), y2: yc - d * sp.sin(tc), t2: tc + f2,
    }
    return cs.define_cluster(
        "user_line2",
        [x1, y1, t1, x2, y2, t2],
        [
            ("xc", "position", (x1 + x2) / 2),
            ("yc", "position", (y1 + y2) / 2),
            ("thc", "orientation", thc),
            ("phi1", "relative", t1 - thc),
            ("phi2", "relative", t2 - thc),
            ("d", "shape", sp.sqrt((x1 - x2) ** 2 + (y1 - y2) ** 2) / 2),
        ],
        inverse=kw.pop("inverse", inverse),
        **kw,
    )


def test_user_defined_cluster_gives_the_same_numbers_as_the_builtin():
    user, built = user_line2(), cs.cluster("line2")
    rng = np.random.default_rng(0)
    R = rng.uniform(-10, 10, (50, 6))
    C = built.forward(R)
    dC = rng.normal(size=C.shape)
    for f in (lambda c: c.forward(R), lambda c: c.jacobian(R), lambda c: c.inverse(C),
              lambda c: c.inverse_jacobian(C), lambda c: c.robot_velocity(C, dC)):
        np.testing.assert_allclose(f(user), f(built), atol=1e-12)
    np.testing.assert_allclose(user.forward(R[0]), built.forward(R[0]), atol=1e-12)


def test_user_cluster_without_inverse_solves_invkin_by_newton():
    # triangle3's forward kinematics only: INVKIN and J^-1 must come out numerically and agree
    # with the closed form of the built-in.
    args = builtins.TRIANGLE3.define_args()
    args.pop("inverse")
    built = cs.cluster("triangle3")
    rng = np.random.default_rng(1)
    R = rng.uniform(-10, 10, (20, 9))
    R[:, 2::3] = rng.uniform(-3, 3, (20, 3))
    C = built.forward(R)
    guess = lambda C: built.inverse(C) + 0.3 * rng.normal(size=np.shape(C))  # noqa: E731
    user = cs.define_cluster(**args, default_guess=guess)
    assert not user.has_closed_form_inverse
    np.testing.assert_allclose(user.inverse(C), built.inverse(C), atol=1e-9)
    np.testing.assert_allclose(user.inverse_jacobian(C[3]), built.inverse_jacobian(C[3]),
                               atol=1e-8)
    dC = rng.normal(size=9)
    np.testing.assert_allclose(user.robot_velocity(C[4], dC), built.robot_velocity(C[4], dC),
                               atol=1e-8)
    # an explicit guess is used as the starting point
    np.testing.assert_allclose(user.inverse(C[5], guess=R[5] + 0.1), R[5], atol=1e-9)


def test_newton_reports_non_convergence_clearly():
    args = builtins.TRIANGLE3.define_args()
    args.pop("inverse")
    user = cs.define_cluster(**args)
    user.newton_max_iter = 2
    C = np.array([0, 0, 0, 0, 0, 0, 30, 2, 2.5])
    with pytest.raises(ConvergenceError, match="did not converge after 2 iterations"):
        user.inverse(C)


def test_user_compass_convention_and_batching():
    user = user_line2(convention="compass")
    built = cs.cluster("line2", convention="compass")
    R = np.random.default_rng(2).uniform(-5, 5, (3, 4, 6))
    np.testing.assert_allclose(user.forward(R), built.forward(R), atol=1e-12)


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda v: v[:-1], "expected n\\*m = 6 cluster variables, got 5"),
        (lambda v: [v[0], v[1], v[2], ("phi1", "relative", v[3][2]), ("d", "shape", v[5][2]),
                    ("e", "shape", v[5][2] * 2)],
         "wrong DOF count .* expected .*'relative': 2, 'shape': 1"),
        (lambda v: [*v[:5], ("d", "shape", sp.Integer(3))], r"\(d\): expression depends on no"),
        (lambda v: [*v[:5], ("d", "shape", sp.Symbol("z") * 2)],
         r"\(d\): expression uses \['z'\], which are not robot variables"),
        (lambda v: [v[0], v[1], v[3], v[2], v[4], v[5]], "kinds in the order"),
        (lambda v: [*v[:5], ("d", "size", v[5][2])], r"kind expected one of"),
        (lambda v: [*v[:5], ("phi2", "shape", v[5][2])], "expected distinct names"),
        (lambda v: [*v[:4], ("phi2", "relative", v[3][2] * 2), v[5]], "not independent"),
    ],
)
def test_bad_user_definitions_are_rejected_with_a_clear_error(mutate, match):
    x1, y1, t1, x2, y2, t2 = sp.symbols("x1 y1 theta1 x2 y2 theta2")
    thc = sp.atan2(y1 - y2, x1 - x2)
    good = [
        ("xc", "position", (x1 + x2) / 2),
        ("yc", "position", (y1 + y2) / 2),
        ("thc", "orientation", thc),
        ("phi1", "relative", t1 - thc),
        ("phi2", "relative", t2 - thc),
        ("d", "shape", sp.sqrt((x1 - x2) ** 2 + (y1 - y2) ** 2) / 2),
    ]
    with pytest.raises(ValueError, match=match):
        cs.define_cluster("bad", [x1, y1, t1, x2, y2, t2], mutate(good))


def test_bad_inverse_and_robot_variables():
    x = sp.symbols("a0:5")
    with pytest.raises(ValueError, match="robot_vars: expected a multiple of m = 3"):
        cs.define_cluster("bad", x, [])
    with pytest.raises(ValueError, match=r"inverse: expected an expression for every robot"):
        user_line2(inverse={sp.Symbol("x1"): sp.Symbol("xc")})
    with pytest.raises(ValueError, match=r"inverse\[x1\]: uses \['w'\]"):
        user_line2(inverse=[sp.Symbol("w")] + [sp.Symbol("xc")] * 5)


# ------------------------------------------------------------------------- generated kernels
@functools.cache
def _through_the_user_path(name):
    """A built-in's sympy definition through ``define_cluster`` (derived once a session: the
    6-DOF ones take seconds)."""
    return cs.define_cluster(**builtins.BUILTINS[name].define_args())


# Both tests that use the derivation above run on one test worker, so it is derived once.
through_the_user_path = pytest.mark.xdist_group("definitions-through-the-user-path")


@through_the_user_path
@pytest.mark.parametrize("name", builtins.BUILTINS)
def test_stored_kernels_are_what_the_sympy_definition_generates(name):
    assert builtins.stored_source(name) == _through_the_user_path(name).source, (
        f"stale _generated/{name}.py: run python -m clusterspace.kinematics.builtins --write"
    )
    if name == "line2":  # (the command's own generator: the same code as the user path)
        assert builtins.generated_source(name) == builtins.stored_source(name)


@through_the_user_path
@pytest.mark.parametrize("name", builtins.BUILTINS)
def test_generated_into_kernels_write_what_the_scalar_kernels_return(name):
    """Each kernel's ``<kernel>1_into(..., out)`` (what compiled callers use) fills ``out``
    with exactly the values its ``<kernel>1`` returns (a matrix's entries row by row), and
    only as many as it returns."""
    mod = importlib.import_module(f"clusterspace.kinematics._generated.{name}")
    rng = np.random.default_rng(5)
    into = [k for k in dir(mod) if k.endswith("1_into")]
    assert {"forward1_into", "cluster_velocity1_into", "jacobian1_into",
            "inverse_jacobian1_into"} <= set(into)
    for k in into:
        plain = getattr(mod, k[: -len("_into")])
        nargs = len(inspect.signature(plain).parameters)
        for _ in range(5):
            args = [rng.uniform(-10, 10, mod.SIZE) for _ in range(nargs)]
            want = np.array(plain(*args), dtype=float).ravel()
            assert want.size in (mod.SIZE, mod.SIZE**2), (k, want.size)
            out = np.full(want.size + 2, 7.0)
            getattr(mod, k)(*args, out)
            np.testing.assert_array_equal(out[: want.size], want)
            np.testing.assert_array_equal(out[want.size:], 7.0)


@pytest.mark.parametrize("name", builtins.BUILTINS)
def test_builtins_equal_their_definition_through_the_user_path(name):
    built = cs.cluster(name)
    user = _through_the_user_path(name)
    assert user.cluster_vars == built.cluster_vars and user.kinds == built.kinds
    assert user.units == built.units
    rng = np.random.default_rng(3)
    R = rng.uniform(-10, 10, (10, built.size))
    np.testing.assert_allclose(user.forward(R), built.forward(R), atol=1e-12)
    np.testing.assert_allclose(user.jacobian(R), built.jacobian(R), atol=1e-12)


def test_core_import_does_not_load_sympy():
    code = "import sys, clusterspace as cs; cs.cluster('triangle3').forward([0]*9); " \
           "print('sympy' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": str(SRC)}, check=True)
    assert out.stdout.split() == ["False", "False"]


# ------------------------------------------------------------------------- documentation
def public_callables():
    for name in cs.__all__:
        obj = getattr(cs, name)
        if inspect.isfunction(obj):
            yield name, obj
    for meth in ("forward", "inverse", "jacobian", "inverse_jacobian", "cluster_velocity",
                 "robot_velocity", "condition", "index", "vector", "with_convention", "describe"):
        yield f"Cluster.{meth}", getattr(cs.Cluster, meth)
    import clusterspace.models as models

    for name in models.__all__:  # robots, sensors, estimators: the class documents __init__
        obj = getattr(models, name)
        if inspect.isclass(obj) and obj.__init__ is not object.__init__:
            yield f"models.{name}", obj


@pytest.mark.parametrize("name,obj", list(public_callables()))
def test_every_public_argument_is_documented(name, obj):
    doc = inspect.getdoc(obj) or ""
    assert doc, f"{name} has no docstring"
    for arg in inspect.signature(obj).parameters:
        if arg in ("self", "kw", "params") or arg.startswith("_"):
            continue
        assert arg in doc, f"{name}: argument {arg!r} is not documented"


@pytest.mark.parametrize(
    "module",
    ["clusterspace", "clusterspace.base", "clusterspace.kinematics.dof",
     "clusterspace.kinematics.builtins", "clusterspace.kinematics.symbolic",
     "clusterspace.sim.sweep"],
)
def test_docstring_examples_run(module):
    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


# ------------------------------------------------------------------------- command line
def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "clusterspace", *args], capture_output=True,
                          text=True, env={"PYTHONPATH": str(SRC)})


def test_info_prints_variables_kinds_dof_and_singularities():
    out = run_cli("info", "triangle3")
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for word in ("xc", "beta", "position", "orientation", "relative", "shape",
                 "DOF", "total 9", "singular configurations", "beta = +-pi"):
        assert word in text
    listing = run_cli("info")
    assert all(n in listing.stdout for n in cs.cluster_names())
    planar = run_cli("info", "planar", "-n", "6")
    assert "u5" in planar.stdout and "total 18" in planar.stdout


def test_info_rejects_unknown_cluster():
    out = run_cli("info", "hexagon")
    assert out.returncode == 2
    assert "unknown cluster 'hexagon'" in out.stderr


def test_wrap_angle_edges():
    assert cs.wrap_angle(math.pi) == pytest.approx(math.pi)
    assert cs.wrap_angle(-math.pi) == pytest.approx(math.pi)
    np.testing.assert_allclose(cs.wrap_angle(np.array([7.0, -7.0])),
                               [7 - 2 * math.pi, -7 + 2 * math.pi])


def test_wrap_angle_keeps_angles_in_range_exactly_and_agrees_between_forms():
    from clusterspace.base import wrap_angle_array, wrap_angle_float

    # in range: returned bit for bit (a tiny angle is not rounded away by pi - (pi - a))
    for a in (1e-20, -1e-300, 0.1, -3.0, math.pi, math.nextafter(-math.pi, 0.0)):
        assert wrap_angle_float(a) == a and float(wrap_angle_array(np.array(a))) == a
    rng = np.random.default_rng(5)
    a = np.concatenate([rng.uniform(-50, 50, 2000), rng.uniform(-4, 4, 2000),
                        [-math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, np.nan, np.inf]])
    arr = wrap_angle_array(a)
    one = np.array([wrap_angle_float(float(x)) for x in a])
    np.testing.assert_array_equal(arr, one)  # the same formula, bit for bit (NaN at NaN/inf)
    ok = np.isfinite(a)
    assert np.all((arr[ok] > -math.pi) & (arr[ok] <= math.pi))
    np.testing.assert_allclose(np.cos(arr[ok]), np.cos(a[ok]), atol=1e-12)
    np.testing.assert_allclose(np.sin(arr[ok]), np.sin(a[ok]), atol=1e-12)


def test_kernel_digest_changes_with_a_called_helper():
    from clusterspace.base import kernel_digest

    def module(helper_body):
        g: dict = {}
        exec(f"def helper(x):\n    return {helper_body}\n\n"
             "def kernel(x):\n    return helper(x) * 2.0\n", g)
        return g

    g1, g2 = module("x + 1.0"), module("x + 2.0")
    # numba's cache sees only the kernel's file: the digest must see the helper's code too
    assert kernel_digest(g1["kernel"]) != kernel_digest(g2["kernel"])
    assert kernel_digest(g1["kernel"]) == kernel_digest(module("x + 1.0")["kernel"])
    assert kernel_digest(g1["kernel"], {"helper": g2["helper"]}) == kernel_digest(g2["kernel"])

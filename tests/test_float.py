"""The float build of the core (``controller.core32``, ``controller.precision = "float"``)
against its Python reference computed in float, and against the double build within a
bound derived from the float's unit roundoff.

Where a law is made of ``+ - * /``, comparisons and square roots only, the reference run on
``numpy.float32`` scalars is IEEE single arithmetic operation for operation (numpy's scalar
rules keep float32 op float32 in float32 and round a Python float to float32 before using it
with one; a double square root rounded to float is the float square root, 53 >= 2 * 24 + 2
bits), so the float build must equal it bit for bit.  Where ``EXP`` and ``LOG`` enter (the
ESO's powers), the float build is held to the double build within a running error bound:
every operation rounds with a relative error of at most ``u`` (``2**-24`` in float,
``2**-53`` in double) and each ``EXP`` or ``LOG`` is within :data:`ELEMENTARY_ULPS` ulps.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import Graph, core32, core64, laws, reference, schemes
from controller.binding import PROTOCOLS, ProtocolScalars, core_of, protocol_record
from smdob.scenario import ScenarioError, load

PAPER = str(pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml")
F = np.float32
U32, U64 = 2.0**-24, 2.0**-53  # unit roundoff of float and double
# the assumption the bound rests on: the EXP and LOG of either build are within this many ulps
# of the exact value (an ulp is at most 2u of the value); the C libraries' and the core's own
# float functions are within one
ELEMENTARY_ULPS = 2


def single(x: float) -> float:
    """``x`` rounded to float, as a double: a value both builds take exactly."""
    return float(F(x))


def same(a, b) -> bool:
    return float(a).hex() == float(b).hex() or (a != a and b != b)


def f32(lo: float, hi: float):
    """Floats in ``[lo, hi]``, rounded to float."""
    return st.floats(lo, hi).map(single)


singles = f32(-50.0, 50.0)
small = f32(-1e-6, 1e-6)
values = st.one_of(singles, small, st.sampled_from([0.0, -0.0]))


def one(value, dtype=np.float32) -> np.ndarray:
    return np.full((1, 1), value, dtype=dtype)


@settings(max_examples=300, deadline=None)
@given(st.lists(values, min_size=6, max_size=6), f32(0.1, 5.0), f32(0.1, 5.0))
def test_the_baseline_step_in_float_is_the_reference_in_float(draws, eta, k):
    kind, _ = PROTOCOLS["none"]
    record = protocol_record(ProtocolScalars(eta, k, 1e-3), (), core=core32)
    out = [one(np.nan) for _ in range(3)]
    core32.protocol_rows(kind, record, (), *(one(d) for d in draws), 0, out[0], out[1], out[2], 0, 1, 1)
    want = reference.none_element(F(eta), F(k), *(F(d) for d in draws))
    assert all(isinstance(w, np.float32) for w in want)
    assert all(same(o[0, 0], w) for o, w in zip(out, want)), (out, want)


@settings(max_examples=300, deadline=None)
@given(values, values, f32(1e-5, 0.1), f32(0.1, 3.0), st.booleans())
def test_the_leader_velocity_estimator_in_float_is_the_reference_in_float(w, d, step, degree, implicit):
    arr = one(w)
    core32.cao_ren_rows(arr, one(d), step, np.array([degree], dtype=np.float32), implicit)
    assert same(arr[0, 0], reference.cao_ren_element(F(w), F(d), F(step), F(degree), implicit))


@settings(max_examples=300, deadline=None)
@given(values, f32(1e-4, 0.02), f32(0.1, 20.0), f32(0.1, 20.0))
def test_the_super_twisting_closed_form_in_float_is_the_reference_in_float(b, h, c1, c2):
    want = schemes.super_twisting(F(b), F(h), F(c1), F(c2))
    assert all(same(g, w) for g, w in zip(core32.super_twisting(b, h, c1, c2), want)), want


@settings(max_examples=200, deadline=None)
@given(st.lists(singles, min_size=5, max_size=5))
def test_the_drift_in_float_is_the_reference_in_float(draws):
    x, v, a, b, bc = draws
    out = one(np.nan)
    core32.van_der_pol(one(x), one(v), one(a), one(b), one(bc), out)
    assert same(out[0, 0], (F(b) - F(bc) * F(x) * F(x)) * F(v) - F(a) * F(x))  # (38)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.booleans())
def test_a_rows_brackets_in_float_are_the_reference_in_float(seed, pinned, estimated):
    """Follower 0 of a drawn row: ``b (z_0 - z0) + sum_j a_0j (z_0 - z_j)``, ascending j, every
    operation in float (:meth:`controller.Graph.row_disagreement`'s order)."""
    rng = np.random.default_rng(seed)
    n, m = 5, 2
    adjacency = np.zeros((n, n))
    adjacency[0, 1:] = rng.uniform(0.05, 2.0, n - 1) * (rng.random(n - 1) < 0.7)
    adjacency[0, 1] = adjacency[0, 1] or 0.5  # follower 0 hears the pinned others, or the leader
    pin = np.full(n, 0.3)
    pin[0] = rng.uniform(0.1, 1.0) if pinned else 0.0
    g = Graph(adjacency, pin)
    rb = g.row_brackets(0, m, "float")
    own = rng.normal(size=(3, m))  # x, v, w, rounded by the call
    for buf in (rb.nx, rb.nv, rb.nw):
        buf[:] = rng.normal(size=buf.shape)
    rb.x0[:], rb.v0[:] = rng.normal(size=m), rng.normal(size=m)
    rb(own[0], own[1], own[2] if estimated else None)
    nbrs, a, b = g.in_neighbours(0), g.gains(core_of("float"))[1], F(g.pinning[0])
    for got, z, z_nbr, z_lead, weights in (
        (rb.ex, own[0], rb.nx, rb.x0, a), (rb.evc, own[1], rb.nv, rb.v0, a), (rb.ew, own[2], rb.nw, rb.v0, a),
    ):  # fmt: skip
        for j in range(m):
            zi = F(z[j])
            acc = b * (zi - z_lead[j]) if g.pinned(0) else F(0.0)
            for r in range(len(nbrs)):
                acc += weights[r] * (zi - z_nbr[r, j])
            want = acc if got is not rb.ew or estimated else F(0.0)
            assert same(got[0, j], want), (j, got, want)


def _add(a, b):
    """``(value, bound)`` of a float sum from the ``(value, bound)`` of its terms, rounding ``u``."""
    (x, ex), (y, ey), u = a, b, _add.u
    return x + y, ex + ey + u * (abs(x + y) + ex + ey)


def _mul(a, b):
    (x, ex), (y, ey), u = a, b, _add.u
    return x * y, abs(x) * ey + abs(y) * ex + ex * ey + u * (abs(x) + ex) * (abs(y) + ey)


def eso_rates_bound(xi, a_hat, rho, lam1, th1, u):
    """A bound on the error of the core's ``smdob_eso_rates`` (eq. 12, Remark 5's form) in
    arithmetic of unit roundoff ``u``, its operations in its order: ``(ds bound, da bound)``.
    The inputs are exact; ``lg = LOG|xi|`` is within ``ELEMENTARY_ULPS`` ulps; the exponent
    ``p lg`` carries that error times ``p`` and its own rounding; ``EXP`` turns an error ``e``
    of its argument into a relative error ``expm1(e)`` of its value and adds its own."""
    _add.u = u
    fn = 2 * ELEMENTARY_ULPS * u  # relative error of one EXP or LOG
    sg = 1.0 if xi > 0 else -1.0
    lg = math.log(abs(xi))
    e_lg = abs(lg) * fn

    def power(p):  # sig(xi, p) = sg EXP(p lg)
        t, et = _mul((p, 0.0), (lg, e_lg))
        g = math.exp(t)
        return sg * g, g * ((1 + fn) * math.exp(et) - 1)

    g1, gt = power(lam1), power(th1)
    r = g1[0] / xi
    r = (r, (g1[1] / abs(xi)) * (1 + u) + u * abs(r))  # |xi|**(lam1 - 1)
    ds = _add((a_hat, 0.0), _mul((rho, 0.0), _add(g1, gt)))  # (12), first line
    da = _mul(_mul((rho, 0.0), (rho, 0.0)), _add(_mul(g1, r), _mul(gt, r)))  # (12), second line
    return ds[1], da[1]


# magnitudes where no term of eq. (12) leaves float's normal range (|xi|**th2 with th2 < 3)
normal_xi = st.one_of(f32(1e-9, 1e9), f32(-1e9, -1e-9))


@settings(max_examples=400, deadline=None)
@given(normal_xi, singles, f32(0.1, 20.0), f32(0.51, 0.99),
       f32(1.0, 2.0))  # fmt: skip
def test_the_eso_rates_in_float_are_the_doubles_within_their_derived_rounding(xi, a, rho, lam1, th1):
    want = core64.eso_rates(xi, a, rho, lam1, th1)
    assert all(same(w, v) for w, v in zip(want, laws.eso_rates(xi, a, rho, lam1, th1)))
    got = core32.eso_rates(xi, a, rho, lam1, th1)
    bound32, bound64 = eso_rates_bound(xi, a, rho, lam1, th1, U32), eso_rates_bound(xi, a, rho, lam1, th1, U64)
    for g, w, b32, b64 in zip(got, want, bound32, bound64):
        assert abs(g - w) <= b32 + b64, (g, w, b32 + b64)


def test_the_bound_is_not_loose_by_orders_of_magnitude():
    """The worst float error over a grid of the ESO error's magnitudes is within a factor 64
    of its bound: a bound that vast would let anything through."""
    worst = 0.0
    for xi in np.geomspace(1e-9, 1e9, 400, dtype=np.float32):
        for lam1, th1 in ((0.6, 1 / 0.6), (0.8, 1.25)):
            args = (float(xi), 0.0, 2.0, single(lam1), single(th1))
            want, got = core64.eso_rates(*args), core32.eso_rates(*args)
            bounds = eso_rates_bound(*args, U32)
            worst = max(worst, *(abs(g - w) / b for g, w, b in zip(got, want, bounds)))
    assert 1 / 64 < worst <= 1.0, worst


def test_the_precision_key_is_checked_and_named():
    assert load(PAPER).protocol.precision == "double"
    assert load(PAPER, ["controller.precision=float"]).protocol.precision == "float"
    with pytest.raises(ScenarioError, match=r"^controller\.precision: expected one of 'double', 'float', got 'half'$"):
        load(PAPER, ["controller.precision=half"])


def test_a_sweep_against_double_gives_each_points_errors_over_doubles(tmp_path, capsys):
    import json

    from smdob import cli

    out = tmp_path / "axes"
    argv = ["sweep", PAPER, "--set", "duration_s=2", "--set", "metrics.tail_s=1", "--seeds", "1"]
    argv += ["--axis", "controller.scheme=euler,implicit", "--axis", "controller.precision=double,float"]
    argv += ["--against", "controller.precision=double", "--jobs", "1", "--no-figures", "--no-thresholds"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    result = json.loads((out / "axes.json").read_text())
    by = {tuple(r["values"]): r for r in result["rows"]}
    for r in result["ratios"]:
        point, base = tuple(r["values"]), (r["values"][0], "double")
        for metric in ("tracking_rms_tail", "unmatched_estimation_rms_tail"):
            assert r[metric] == by[point][metric] / by[base][metric], (r, metric)
        assert point[1] == "float" or r["tracking_rms_tail"] == 1.0
    assert by[("implicit", "float")]["tracking_rms_tail"] != by[("implicit", "double")]["tracking_rms_tail"]
    assert "tracking / at double" in capsys.readouterr().out


@pytest.mark.parametrize(
    "against, needle",
    [
        ("controller.scheme=euler", "--against 'controller.scheme=euler': expected KEY=VALUE with KEY one of the axes"),
        ("controller.precision=half", "'half' is not a value of --axis controller.precision"),
    ],
)
def test_a_bad_against_is_one_line_and_status_2(against, needle, tmp_path, capsys):
    from smdob import cli

    argv = ["sweep", PAPER, "--seeds", "1", "--jobs", "1", "--no-figures", "--out", str(tmp_path)]
    argv += ["--axis", "controller.precision=double,float", "--against", against]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-50.0, 50.0), min_size=5, max_size=5), f32(0.1, 5.0), f32(0.1, 5.0))
def test_the_baseline_step_object_in_float_rounds_its_double_inputs_and_is_the_reference_in_float(draws, eta, k):
    """The step object as the engines use it: double inputs, each rounded to float32 where it
    enters, the drift of eq. (38) in float on the rounded state, the step in float; the
    command a float32 value."""
    from controller import ProtocolParams, make_protocol
    from plant_sim.dynamics import VanDerPol

    x, v, ex, evc, v_ff = draws
    params = ProtocolParams(protocol="none", eta=eta, k=k, precision="float")
    proto = make_protocol(params, VanDerPol().drift((1, 1), "float"), (1, 1))
    got = proto.step(*(np.full((1, 1), d) for d in draws))
    assert got.dtype == np.float32 and proto.sliding.dtype == np.float32
    xf, vf = F(x), F(v)
    fx = (F(3.0) - F(3.0) * xf * xf) * vf - F(2.0) * xf  # (38), a = 2, b = 3, b c = 3
    want = reference.none_element(F(eta), F(k), xf, vf, F(ex), F(evc), F(v_ff), fx)
    assert same(got[0, 0], want[0]) and same(proto.sliding[0, 0], want[1]), (got, want)

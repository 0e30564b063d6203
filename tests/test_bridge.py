"""Issue 14: a resumed controller crosses its gap in strides (``Protocol.stride``,
``controller.crossing``): a step inside ``stride(n)`` is, bit for bit, the step of the
same objects built at an ``n`` times lower rate (for the strides tested here, where
``n h`` rounds as ``1 / (rate / n)`` does; others differ by an ulp of ``h``), and leaving
it restores the rate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import crossed, crossing, make_protocol
from smdob.scenario import load

PAPER = "scenarios/paper.toml"


def _inputs(rng, shape):
    return [rng.normal(size=shape) for _ in range(5)]


def _protocol(sc, rate_hz, shape):
    return make_protocol(dataclasses.replace(sc.protocol, rate_hz=rate_hz), lambda x, v: 0.1 * x - v, shape)


@pytest.mark.parametrize("protocol", ["theorem11", "theorem7", "none"])
@pytest.mark.parametrize("scheme", ["implicit", "euler"])
def test_a_strided_step_is_the_step_of_the_same_protocol_at_the_lower_rate(protocol, scheme):
    sc = load(PAPER, [f"controller.protocol={protocol}", f"controller.scheme={scheme}"])
    rng = np.random.default_rng(3)
    shape, n = (2, sc.m), 7
    fine, coarse, plain = (_protocol(sc, r, shape) for r in (sc.rate_hz, sc.rate_hz / n, sc.rate_hz))
    for _ in range(5):  # the same history at the fine rate
        args = _inputs(rng, shape)
        fine.step(*args)
        plain.step(*args)
    coarse.restore(fine.snapshot())
    args = _inputs(rng, shape)
    with fine.stride(n):
        got = fine.step(*args).copy()
    want = coarse.step(*args)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(_arrays(fine), _arrays(coarse))
    # and after it, the fine rate again: the same as a protocol that never strode
    plain.restore(fine.snapshot())
    args = _inputs(rng, shape)
    np.testing.assert_array_equal(fine.step(*args), plain.step(*args))
    if protocol != "none":  # (the stride moves the state: the test can tell the rates apart)
        with fine.stride(n):
            fine.step(*args)
        plain.step(*args)
        assert not np.array_equal(_arrays(fine), _arrays(plain))


def _arrays(proto) -> np.ndarray:
    """Every array of a protocol's state, flattened into one."""

    def walk(state):
        for value in state.values():
            if isinstance(value, dict):
                yield from walk(value)
            elif isinstance(value, np.ndarray):
                yield value.ravel()

    return np.concatenate([np.zeros(0), *walk(proto.snapshot())])


def test_a_strided_leader_velocity_step_is_the_step_at_the_lower_rate():
    sc = load(PAPER, [])
    fine, plain = sc.leader_velocity_estimator(), sc.leader_velocity_estimator()
    rng = np.random.default_rng(4)
    w0 = rng.normal(size=(sc.n, sc.m))
    fine.start(w0)
    plain.start(w0)
    d = rng.normal(size=(sc.n, sc.m))
    with fine.stride(5):
        fine.step(d)
    coarse = load(PAPER, [f"controller.rate_hz={sc.rate_hz / 5}"]).leader_velocity_estimator()
    coarse.start(w0)
    coarse.step(d)
    np.testing.assert_array_equal(fine.w, coarse.w)
    plain.step(d)
    assert not np.array_equal(fine.w, plain.w)
    assert fine.h == 1.0 / sc.rate_hz


@settings(max_examples=300, deadline=None)
@given(periods=st.integers(0, 6000), most=st.integers(1, 200))
def test_a_crossing_covers_the_periods_exactly_in_at_most_the_most_steps(periods, most):
    parts = crossing(periods, most)
    assert sum(stride * count for stride, count in parts) == periods
    assert sum(count for _, count in parts) == min(periods, most)
    strides = [stride for stride, _ in parts]
    assert all(count > 0 for _, count in parts) and strides == sorted(strides, reverse=True)
    assert not strides or strides[0] - strides[-1] <= 1  # as even as the periods allow
    assert periods > most or strides in ([], [1])
    ends = list(crossed(periods, most))  # each step's end, in periods crossed
    assert len(ends) == min(periods, most) and ends == sorted(set(ends)) and ends[-1:] in ([], [periods])
    assert [b - a for a, b in zip([0, *ends], ends)] == [stride for stride, count in parts for _ in range(count)]

"""Properties of the impairment models (issue 4, first part): seeded, bounded, as configured."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.impairment import Channel, ChannelModel, GilbertElliott

prob = st.floats(0.0, 1.0, allow_nan=False)


def _send(ch: Channel, n: int, period: float = 1e-3):
    return [ch.send(k * period, k) for k in range(n)]


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 0.9), st.integers(0, 2**32 - 1))
def test_bernoulli_loss_within_a_binomial_interval(p, seed):
    n = 4000
    ch = Channel("e", ChannelModel(loss=p), seed)
    lost = sum(1 for arrivals in _send(ch, n) if not arrivals)
    # |k - n p| <= 4.4 sigma: a false alarm about once in 100 000 runs
    assert abs(lost - n * p) <= 4.4 * math.sqrt(n * p * (1 - p)) + 1
    assert ch.realised()["lost"] == lost and ch.realised()["sent"] == n


@settings(max_examples=15, deadline=None)
@given(st.floats(0.05, 0.5), st.floats(0.05, 0.5), st.floats(0.0, 0.3), st.floats(0.5, 1.0), st.integers(0, 2**32 - 1))
def test_gilbert_elliott_long_run_loss_matches_its_stationary_formula(p, r, lg, lb, seed):
    """With p, r >= 0.05 the chain forgets its state within about 1 / (p + r) <= 10 messages,
    so 100 000 messages give at least 10 000 independent ones: a standard deviation of at
    most 0.005 on the loss rate; the test allows 0.025 (5 sigma)."""
    burst = GilbertElliott(p, r, lg, lb)
    ch = Channel("e", ChannelModel(burst=burst), seed)
    n = 100_000
    lost = int(np.isnan(ch.schedule(np.arange(n) * 1e-3)[0]).sum())
    assert abs(lost / n - burst.stationary_loss) < 0.025


def test_gilbert_elliott_losses_come_in_bursts():
    """Same long-run loss, longer runs than independent losses: the point of the model."""
    burst = GilbertElliott(p=0.02, r=0.2, loss_good=0.0, loss_bad=1.0)
    ch = Channel("e", ChannelModel(burst=burst), 1)
    runs, current = [], 0
    for arrivals in _send(ch, 50_000):
        if not arrivals:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    assert sum(runs) / len(runs) > 3.0  # mean burst 1 / r = 5; independent losses give ~1.1


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.0, 0.05),
    st.floats(0.0, 0.05),
    st.sampled_from(["uniform", "normal"]),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_delays_are_within_bounds_and_never_negative(delay, jitter, kind, reorder, seed):
    ch = Channel("e", ChannelModel(delay_s=delay, jitter_s=jitter, jitter=kind, reorder=reorder), seed)
    for k, arrivals in enumerate(_send(ch, 500)):
        (arrives,) = arrivals
        d = arrives - k * 1e-3
        assert d >= 0.0
        if kind == "uniform" and reorder:
            assert d <= delay + jitter + 1e-12


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 0.02), st.floats(0.0, 0.02), prob, prob, st.integers(0, 2**32 - 1))
def test_order_is_kept_when_reordering_is_off(delay, jitter, loss, dup, seed):
    ch = Channel("e", ChannelModel(delay_s=delay, jitter_s=jitter, loss=loss, duplicate=dup), seed)
    arrivals = [t for ts in _send(ch, 500) for t in ts]
    assert arrivals == sorted(arrivals)


def test_reordering_on_lets_messages_overtake():
    ch = Channel("e", ChannelModel(delay_s=0.01, jitter_s=0.01, reorder=True), 3)
    arrivals = [ts[0] for ts in _send(ch, 500)]
    assert arrivals != sorted(arrivals)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), prob, prob)
def test_the_same_seed_gives_the_same_events(seed, loss, dup):
    model = ChannelModel(delay_s=0.005, jitter_s=0.002, loss=loss, duplicate=dup, burst=GilbertElliott(0.1, 0.3))
    a, b = Channel("e", model, seed), Channel("e", model, seed)
    _send(a, 300)
    _send(b, 300)
    assert a.events == b.events


def test_duplicates_are_logged_and_arrive_twice():
    ch = Channel("e", ChannelModel(duplicate=1.0), 0)
    assert all(len(ts) == 2 for ts in _send(ch, 10))
    assert sum(e.what == "duplicated" for e in ch.events) == 10


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"loss": 1.5}, "loss"),
        ({"loss": float("nan")}, "loss"),
        ({"delay_s": -1.0}, "delay_s"),
        ({"jitter": "cauchy"}, "jitter"),
        ({"duplicate": -0.1}, "duplicate"),
        ({"reorder": "yes"}, "reorder"),
    ],
)
def test_bad_models_name_the_parameter(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        ChannelModel(**kwargs)


def test_a_chain_that_never_moves_is_refused():
    with pytest.raises(ValueError, match="p and r"):
        GilbertElliott(0.0, 0.0)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), prob, prob, st.booleans(), st.integers(1, 9000))
def test_one_message_at_a_time_or_all_at_once_gives_the_same_arrivals(seed, loss, dup, reorder, split):
    """The delay line of ``smdob run`` sends one message at a time, the virtual network a
    whole schedule: for one seed they must make the same decisions (more than one block)."""
    model = ChannelModel(
        delay_s=0.004, jitter_s=0.003, loss=loss, duplicate=dup, reorder=reorder, burst=GilbertElliott(0.05, 0.4)
    )
    times = [k * 1e-3 for k in range(10_000)]
    a, b = Channel("e", model, seed), Channel("e", model, seed)
    one = [a.send(t, k) for k, t in enumerate(times)]
    first, copy = b.schedule(times[:split])
    rest = b.schedule(times[split:])
    first, copy = np.concatenate([first, rest[0]]), np.concatenate([copy, rest[1]])
    many = [[float(x) for x in (f, c) if not math.isnan(x)] for f, c in zip(first, copy)]
    assert one == many
    assert a.events == b.events


def test_changing_the_loss_rate_keeps_the_delays():
    """Common random numbers: two sweep points differ by their parameters, not by their luck."""
    times = np.arange(2000) * 1e-3
    low = Channel("e", ChannelModel(delay_s=0.01, jitter_s=0.005, reorder=True, loss=0.1), 5).schedule(times)[0]
    high = Channel("e", ChannelModel(delay_s=0.01, jitter_s=0.005, reorder=True, loss=0.4), 5).schedule(times)[0]
    both = ~np.isnan(low) & ~np.isnan(high)
    assert np.isnan(low).sum() < np.isnan(high).sum() and both.sum() > 1000
    assert np.array_equal(low[both], high[both])
    assert np.isnan(high[np.isnan(low)]).all()  # what the low rate lost, the high one lost too


def _every_number_drawn(model: ChannelModel, seed: int, times: np.ndarray):
    """Arrivals as the channels' stream lays them out, every number drawn whether the model
    uses it or not: per block of 4096 messages the four uniforms (loss, the chain's move and
    its state's loss, copy), then the two delays (jitter noise: uniform on [-1, 1] or normal)."""
    rng, n, bad = np.random.default_rng(seed), 4096, False
    lost, d1, d2, dup = [], [], [], []
    for _ in range(-(-times.size // n)):
        u_loss, u_move, u_state, u_dup = (rng.random(n) for _ in range(4))
        noise = [rng.uniform(-1.0, 1.0, n) if model.jitter == "uniform" else rng.standard_normal(n) for _ in "12"]
        block = u_loss < model.loss
        if model.burst is not None:
            b = model.burst
            for i in range(n):
                bad = (u_move[i] >= b.r) if bad else (u_move[i] < b.p)
                block[i] |= u_state[i] < (b.loss_bad if bad else b.loss_good)
        lost.append(block)
        dup.append(u_dup < model.duplicate)
        d1.append(np.maximum(0.0, model.delay_s + model.jitter_s * noise[0]))
        d2.append(np.maximum(0.0, model.delay_s + model.jitter_s * noise[1]))
    k = times.size
    lost, dup, d1, d2 = (np.concatenate(a)[:k] for a in (lost, dup, d1, d2))
    a1 = np.where(lost, np.nan, times + d1)
    a2 = np.where(lost | ~dup, np.nan, times + d2)
    if not model.reorder:  # each arrival no earlier than any before it, first then copy
        last = -math.inf
        for i in range(k):
            for a in (a1, a2):
                if not math.isnan(a[i]):
                    a[i] = last = max(a[i], last)
    return a1, a2


MIXES = [
    (loss, dup, jitter, kind, bursty, reorder)
    for loss in (0.0, 0.25)
    for dup in (0.0, 0.2)
    for jitter in (0.0, 0.003)
    for kind in ("uniform", "normal")
    for bursty in (False, True)
    for reorder in (False, True)
]


@pytest.mark.parametrize("mix", range(len(MIXES)))
def test_numbers_a_model_does_not_use_are_skipped_without_changing_a_decision(mix):
    """A channel skips (advances its generator past) the numbers its model has no use for;
    its decisions are still those of drawing them all, for every mix of what a model uses,
    over more than one block, whether the messages go in schedules or one at a time."""
    loss, dup, jitter, kind, bursty, reorder = MIXES[mix]
    burst = GilbertElliott(0.05, 0.4) if bursty else None
    model = ChannelModel(
        delay_s=0.004, jitter_s=jitter, jitter=kind, loss=loss, duplicate=dup, reorder=reorder, burst=burst
    )
    times = np.arange(9000) * 1e-3
    want_first, want_copy = _every_number_drawn(model, 1000 + mix, times)
    ch = Channel("e", model, 1000 + mix)
    first, copy = ch.schedule(times[:3000])
    one = [ch.send(float(t), 3000 + k) for k, t in enumerate(times[3000:6000])]
    rest = ch.schedule(times[6000:])
    first, copy = np.concatenate([first, rest[0]]), np.concatenate([copy, rest[1]])
    scheduled = np.r_[0:3000, 6000:9000]
    assert np.array_equal(first, want_first[scheduled], equal_nan=True)
    assert np.array_equal(copy, want_copy[scheduled], equal_nan=True)
    assert one == [[float(a) for a in (want_first[k], want_copy[k]) if not math.isnan(a)] for k in range(3000, 6000)]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 300), st.booleans(), st.floats(-1.0, 1.0))
def test_the_compiled_arrivals_are_the_interpreted_ones(seed, n, reorder, last):
    """The virtual network's arrivals compiled (where numba is loaded), as written and in
    array operations (a process without numba: a controller's) agree bit for bit."""
    import numba  # noqa: F401 - loaded, as in a plant's or a simulator's process

    from transport.impairment import _arrivals_loop, _arrivals_numpy, _kernel

    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.random(n) * 1e-3)
    lost, dup = rng.random(n) < 0.3, rng.random(n) < 0.3
    d1, d2 = rng.random(n) * 0.01, rng.random(n) * 0.01
    if n > 3:  # the edges the valid inputs never give: a NaN delay, -inf, a tie with ``last``
        d1[0], d2[1], times[2], d1[3] = np.nan, np.nan, -np.inf, last - times[3]
        dup[1] = True
    want = _arrivals_numpy(times, lost, d1, d2, dup, last, reorder)
    compiled = _kernel(_arrivals_loop)
    assert compiled is not _arrivals_numpy and compiled is not _arrivals_loop  # numba's
    for fn in (compiled, _arrivals_loop):
        got = fn(times, lost, d1, d2, dup, last, reorder)
        assert np.array_equal(got[0], want[0], equal_nan=True) and np.array_equal(got[1], want[1], equal_nan=True)
        assert got[2] == want[2]

"""The networks' tanh (cc_rl._nb.fdlibm) is glibc's: bit for bit on recorded vectors of glibc's FMA
build (where its SSE2 build differs, and where a wrong operation shows), on any host; bit for bit
against libm itself on a million inputs and at the edges of every branch of its C code, where libm
is glibc's FMA build; within 2.5 ulp of an extended-precision tanh (fdlibm's own error reaches
about 2.2 ulp near |x| = 0.23), odd, saturating, and exact on zeros, subnormals, infinities and NaN."""

from __future__ import annotations

import math
import platform
import struct
from pathlib import Path

import numpy as np
import pytest

from cc_rl._nb import fdlibm
from cc_rl._nb.jit import jit


@jit(cache=False)
def _ours_tanh(x, out):
    for i in range(x.shape[0]):
        out[i] = fdlibm.tanh(x[i])


@jit(cache=False)
def _ours_expm1(x, out):
    for i in range(x.shape[0]):
        out[i] = fdlibm.expm1(x[i])


def _f(bits: str) -> float:
    return struct.unpack(">d", bytes.fromhex(bits))[0]


VECTORS = [line.split() for line in Path(__file__).with_name("fdlibm_vectors.txt").read_text().splitlines() if not line.startswith("#")]


NOT_FMA_BUILD = "libm here does not compute as glibc's FMA build (asked where its builds differ)"


def _libm_is_glibc_fma_build() -> bool:
    """Whether libm computes like glibc's FMA build, asked where its builds differ (a recorded vector):
    glibc picks that build on CPUs with FMA and AVX2; a tunable, another CPU or another libm may not."""
    _, x, y = next(v for v in VECTORS if v[0] == "expm1")
    return platform.machine() == "x86_64" and math.expm1(float.fromhex(x)).hex() == y


def _neighbourhood(points, ulps=24):
    """Every float within ``ulps`` steps of each point, both signs."""
    out = []
    for p in points:
        x = float(p)
        lo = x
        for _ in range(ulps):
            lo = math.nextafter(lo, -math.inf)
        v = lo
        for _ in range(2 * ulps + 1):
            out.append(v)
            v = math.nextafter(v, math.inf)
    a = np.array(out)
    return np.concatenate([a, -a])


def _expm1_edges():
    """The arguments where s_expm1.c changes branch: |x| = 0.5 ln2 and 1.5 ln2 (high-word thresholds),
    2^-54, -56 ln2, the overflow threshold, where the reduction's k steps ((k + 1/2) ln2: its k = 19/20
    and 56/57 switches, and k = 1024)."""
    pts = [_f("3fd62e4300000000"), _f("3ff0a2b200000000"), 2.0**-54, _f("4043687a00000000"), _f("40862e42fefa39ef")]
    pts += [(k + 0.5) * math.log(2.0) for k in list(range(0, 70)) + list(range(1015, 1024))]
    return pts


def _tanh_edges():
    """tanh's own switches (2^-55, 1, 22) and the x whose 2|x| falls on an edge of expm1."""
    return [2.0**-55, 1.0, 22.0] + [0.5 * p for p in _expm1_edges()]


def _samples(n, seed):
    rng = np.random.default_rng(seed)
    mag = 10.0 ** rng.uniform(-20.0, 1.7, n)  # 1e-20 to 50: every branch, most of them in (1e-3, 22)
    return mag * rng.choice([-1.0, 1.0], n)


SPECIAL = np.array(
    [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, -5e-324, 2.2250738585072014e-308, -2.2250738585072014e-308, 1e-300, 1e300, -1e300]
)


def _libm_expm1(v):
    """libm's expm1 (Python raises where it overflows to inf)."""
    try:
        return math.expm1(v)
    except OverflowError:
        return math.inf


def _same_bits(a, b):
    return (a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))


def _tanh(x):
    out = np.empty_like(x)
    _ours_tanh(x, out)
    return out


def test_both_give_glibcs_fma_bits_on_the_recorded_vectors_on_any_host():
    for name, f in (("tanh", _ours_tanh), ("expm1", _ours_expm1)):
        rows = [v for v in VECTORS if v[0] == name]
        assert len(rows) > 100
        x = np.array([float.fromhex(v[1]) for v in rows])
        want = np.array([float.fromhex(v[2]) for v in rows])
        got = np.empty_like(x)
        f(x, got)
        bad = ~_same_bits(got, want)
        assert not bad.any(), f"{name} differs from glibc's FMA build at {[rows[i][1] for i in np.flatnonzero(bad)[:5]]}"


@pytest.mark.skipif(
    not _libm_is_glibc_fma_build(), reason="libm here does not compute as glibc's FMA build (asked where its builds differ)"
)
def test_tanh_is_libms_bit_for_bit_on_a_million_inputs_and_at_every_edge():
    x = np.concatenate([_samples(1_000_000, 0), _neighbourhood(_tanh_edges()), SPECIAL])
    libm = np.array([math.tanh(v) for v in x])  # Python's math.tanh: libm itself
    bad = ~_same_bits(_tanh(x), libm)
    assert not bad.any(), f"differs from libm at {x[bad][:5].tolist()}"


@pytest.mark.skipif(
    not _libm_is_glibc_fma_build(), reason="libm here does not compute as glibc's FMA build (asked where its builds differ)"
)
def test_expm1_is_libms_bit_for_bit_over_the_whole_range():
    rng = np.random.default_rng(1)
    wide = 10.0 ** rng.uniform(-20.0, 2.86, 200_000) * rng.choice([-1.0, 1.0], 200_000)  # up to ~724: past overflow
    top = rng.uniform(709.0, 709.79, 20_000)  # the last exponent steps (k = 1024) and the overflow threshold
    x = np.concatenate([rng.uniform(-45.0, 45.0, 200_000), wide, top, _neighbourhood(_expm1_edges()), SPECIAL])
    ours = np.empty_like(x)
    _ours_expm1(x, ours)
    libm = np.array([_libm_expm1(v) for v in x])
    bad = ~_same_bits(ours, libm)
    assert not bad.any(), f"differs from libm at {x[bad][:5].tolist()}"


def test_tanh_is_within_2_5_ulp_of_extended_precision_on_any_host():
    x = np.concatenate([_samples(400_000, 2), _neighbourhood(_tanh_edges())])
    ours = _tanh(x)
    ref = np.tanh(x.astype(np.longdouble))  # x87 extended precision (64-bit mantissa) where numpy has it
    if np.finfo(np.longdouble).nmant < 60:
        pytest.skip("no extended-precision long double here")
    err = np.abs(ours.astype(np.longdouble) - ref) / np.spacing(np.abs(ref.astype(np.float64)))  # in ulps of the exact value
    assert float(err.max()) <= 2.5


def test_tanh_is_odd_saturates_and_keeps_specials():
    x = np.concatenate([_samples(200_000, 3), _neighbourhood(_tanh_edges())])
    x = np.abs(x)
    assert _same_bits(_tanh(-x), -_tanh(x)).all()
    sp = _tanh(SPECIAL)
    assert sp[0] == 0.0 and not math.copysign(1.0, sp[0]) < 0  # +0
    assert sp[1] == 0.0 and math.copysign(1.0, sp[1]) < 0  # -0
    assert sp[2] == 1.0 and sp[3] == -1.0 and math.isnan(sp[4])
    assert sp[5] == 5e-324 and sp[6] == -5e-324  # tanh(x) = x below 2^-55
    assert sp[10] == 1.0 and sp[11] == -1.0
    big = _tanh(np.array([22.0, 30.0, 1.0, 21.0]))
    assert big[0] == 1.0 and big[1] == 1.0 and 0.76 < big[2] < 0.77 and big[3] == 1.0  # 1 - 2 exp(-42) rounds to 1


def test_the_fixed_order_pass_runs_this_tanh():
    # one tanh layer of weight 1 and bias 0: the pass's output is tanh of its input, exactly
    from cc_rl.policies.inference import mlp_forward

    x = _samples(64, 4)
    weights = np.concatenate([np.eye(64).T.ravel(), np.zeros(64)])
    table = np.array([[64, 64, 1, 0, 64 * 64]], dtype=np.int64)
    out = np.zeros((1, 64))
    mlp_forward(x.reshape(1, -1), weights, table, 64, out)
    assert _same_bits(out[0], _tanh(x)).all()

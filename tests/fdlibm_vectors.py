"""Write ``tests/fdlibm_vectors.txt``: inputs and glibc's outputs of ``tanh`` and ``expm1`` where its FMA
build of ``expm1`` (what glibc runs on CPUs with FMA and AVX2) and its SSE2 build differ, and inputs
that single out a wrong operation of the rational approximation, so that ``tests/test_fdlibm.py``
holds :mod:`cc_rl._nb.fdlibm` to glibc's bits on any host.

Run on x86-64 Linux with glibc 2.36 or later on a CPU with FMA and AVX2:
``python tests/fdlibm_vectors.py``. It asks glibc for its SSE2 build in a second process
(``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA``) and keeps the inputs where the two builds disagree,
with the FMA build's outputs (and refuses to write if the two never disagree: then the FMA build was
not what ran).
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).with_name("fdlibm_vectors.txt")
#: Inputs found by mutating the implementation: an unfused ``1 + hxs Q1`` and ``ln2_lo`` one ulp off
#: change expm1 only there among 20 M random inputs (both builds agree on them).
SINGLED_OUT = {"expm1": ["0x1.1cb2dc8d296d1p+0", "0x1.7c133ee1f5c64p+6"]}


def _inputs(name: str, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if name == "tanh":
        return 10.0 ** rng.uniform(-9.0, 1.4, n) * rng.choice([-1.0, 1.0], n)
    return np.concatenate([rng.uniform(-40.0, 45.0, n // 2), 10.0 ** rng.uniform(-9.0, 2.85, n // 2) * rng.choice([-1.0, 1.0], n // 2)])


def _libm(name: str, xs: np.ndarray) -> list:
    f = getattr(math, name)
    return [f(float(v)).hex() for v in xs]


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--values":  # the child: libm's outputs on the inputs in a file
        name, path = sys.argv[2].split(":", 1)
        xs = np.array([float.fromhex(h) for h in Path(path).read_text().split()])
        print("\n".join(_libm(name, xs)))
        return
    lines = ["# function input output: glibc's tanh and expm1 (FMA build), hex floats; written by tests/fdlibm_vectors.py"]
    tmp = OUT.with_suffix(".inputs")
    for seed, name in enumerate(("tanh", "expm1")):
        xs = _inputs(name, 2_000_000, seed)
        fma = _libm(name, xs)
        tmp.write_text("\n".join(float(v).hex() for v in xs))
        env = dict(os.environ, GLIBC_TUNABLES="glibc.cpu.hwcaps=-AVX2,-FMA")
        sse2 = subprocess.run([sys.executable, __file__, "--values", f"{name}:{tmp}"], env=env, capture_output=True, text=True, check=True)
        differ = [i for i, (a, b) in enumerate(zip(fma, sse2.stdout.split())) if a != b]
        if not differ:
            raise SystemExit(f"{name}: the FMA and SSE2 builds never differ here: is this glibc's FMA build?")
        for i in differ[:400]:
            lines.append(f"{name} {float(xs[i]).hex()} {fma[i]}")
        for h in SINGLED_OUT.get(name, []):
            lines.append(f"{name} {h} {getattr(math, name)(float.fromhex(h)).hex()}")
        print(f"{name}: {len(differ)} of {len(xs)} inputs differ between the builds; kept {min(len(differ), 400)}")
    tmp.unlink()
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")
    assert struct.calcsize("d") == 8


if __name__ == "__main__":
    main()

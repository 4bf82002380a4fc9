"""The compiled twin of the hot path (issue 17): one plain C extension, `cores._twin`, beside the
pure-Python reference. Everything else about the package is in pyproject.toml.

Why a hand-written C extension: setuptools alone builds it (no build-time dependency beyond what
pyproject's [build-system] already needs, so `pip install --no-build-isolation -e .` keeps working from
the lock), the state lives in C structs so a step is one call, and every operation is spelled out in
the order the Python reference performs it, which is what bit-for-bit equality needs (docs/backend.md).

`optional=True`: a machine without a C compiler (or Python headers) still installs; the tools then run
the pure-Python backend and say so once on stderr (cores/twin.py).
Flags: -O2 without fast-math and with -ffp-contract=off (no fused multiply-add: x*y+z rounds twice, as in
Python); x86-64 keeps doubles in SSE2 registers (no x87 excess precision; _twin.c refuses i386 without it).
"""
import hashlib
from pathlib import Path

from setuptools import Extension, setup

# the source's hash goes into the module: cores/twin.py refuses a build older than cores/_twin.c
SOURCE_SHA256 = hashlib.sha256((Path(__file__).parent / "cores" / "_twin.c").read_bytes()).hexdigest()

setup(
    ext_modules=[
        Extension(
            "cores._twin",
            sources=["cores/_twin.c"],
            extra_compile_args=["-O2", "-fno-fast-math", "-ffp-contract=off", "-fno-strict-aliasing"],
            define_macros=[("TWIN_SOURCE_SHA256", f'"{SOURCE_SHA256}"')],
            optional=True,
        )
    ],
)

"""Build of the native flow kernel (an XLA FFI handler in a Python extension module).

Everything else about the package is in pyproject.toml. The kernel is compiled here,
at install time, against the XLA FFI headers that ship with jaxlib (a build
requirement), so the user's compiler is never run at first use.
"""

import importlib.util
import os

from setuptools import Extension, setup


def _ffi_include() -> str:
    # jax.ffi.include_dir() is this directory; finding it without importing jax
    # keeps the build light.
    spec = importlib.util.find_spec("jaxlib")
    if spec is None or spec.origin is None:
        raise RuntimeError("building jaxcave needs jaxlib (for the XLA FFI headers)")
    inc = os.path.join(os.path.dirname(spec.origin), "include")
    if not os.path.exists(os.path.join(inc, "xla", "ffi", "api", "ffi.h")):
        raise RuntimeError(f"jaxlib has no XLA FFI headers under {inc}")
    return inc


setup(
    ext_modules=[
        Extension(
            "jaxcave.flow._flow_ffi",
            sources=["jaxcave/flow/native/flow_ffi.cc"],
            include_dirs=[_ffi_include()],
            language="c++",
            # -ffp-contract=off: no fused multiply-adds, so the weights and sums are
            # the same on every machine; no -march=native, so wheels are portable.
            extra_compile_args=[
                "-std=c++17",
                "-O3",
                "-fvisibility=hidden",
                "-ffp-contract=off",
            ],
            extra_link_args=["-pthread"],
        )
    ],
)

"""Builds occlude's one compiled module (the fast-path kernels); everything else is in pyproject.toml."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "occlusion_cli._kernels._native",
            depends=["occlusion_cli/_kernels/lzf.h", "occlusion_cli/_kernels/crc32.h", "occlusion_cli/_kernels/avx2.h"],
            sources=["occlusion_cli/_kernels/native.c", "occlusion_cli/_kernels/crease.c",
                     "occlusion_cli/_kernels/lzf.c", "occlusion_cli/_kernels/crc32.c"],
            # -ffp-contract=off: no fused multiply-adds, so float arithmetic matches numpy's.
            # -falign-functions=64: every function starts on a cache line, so that a kernel's
            # speed does not move with the size of unrelated code before it (the unchanged
            # crease kernel ran 4-11 % slower after other kernels grew, 0.93-0.99 aligned)
            extra_compile_args=["-O3", "-std=c99", "-fno-math-errno", "-ffp-contract=off", "-falign-functions=64"],
        )
    ]
)

"""The C core of the control law (controller/core/), built by pip install as two
extension modules: controller.core64 in double and controller.core32 in float."""

from setuptools import Extension, setup

# IEEE arithmetic, operation for operation: no contraction into fused multiply-adds, no fast-math
FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"]
SOURCES = ["controller/core/smdob.c", "controller/core/smdob_mathf.c", "controller/core/module.c"]


def core(name: str, macros: list) -> Extension:
    return Extension(
        name,
        SOURCES,
        include_dirs=["controller/core"],
        depends=["controller/core/smdob.h"],
        define_macros=macros,
        extra_compile_args=FLAGS,
        libraries=["m", "pthread"],
    )


setup(ext_modules=[core("controller.core64", []), core("controller.core32", [("SMDOB_FLOAT", "1")])])

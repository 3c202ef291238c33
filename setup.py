"""The one compiled module (the rest of the build is pyproject.toml): twin/arm/_scalar.c, the
arm's single-configuration kinematics (the closed form, the numeric IK's search, the
Jacobian), built by the install with the machine's C compiler. No fused multiply-add, so its
results are those of the same maths in Python, bit for bit."""

import numpy
from setuptools import Extension, setup

setup(ext_modules=[Extension("twin.arm._scalar", ["twin/arm/_scalar.c"],
                             include_dirs=[numpy.get_include()],  # it returns numpy arrays
                             extra_compile_args=["-O2", "-ffp-contract=off"])])

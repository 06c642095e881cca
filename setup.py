"""Build of finplan's two optional C extensions (the project's metadata is in pyproject.toml).

``finplan._fastfmt`` writes and reads the large files: trajectory CSV and JSON rows, G-code lines,
the numbers of G-code words and of trajectory CSVs, the limits gate's words of a program (the
references: :mod:`finplan.program.fixedfmt`, :mod:`finplan.program.gcode_read`, pandas).
``finplan._fastgeom`` runs the plan's per-point stages (minimum-spin frames and quaternions, the
time law's phases and samples, a mesh toolpath's rays and hits); it is built without fused
multiply-adds or fast math, so it gives numpy's bits.  Both are optional: where no C compiler is
found the install goes on without them and finplan uses the numpy code, which gives the same
bytes and bits (the tests compare the two).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("finplan._fastfmt", ["src/finplan/_fastfmt.c"], optional=True,
                             extra_compile_args=["-O2"]),
                   Extension("finplan._fastgeom", ["src/finplan/_fastgeom.c"], optional=True,
                             extra_compile_args=["-O3", "-ffp-contract=off", "-fno-fast-math"])])

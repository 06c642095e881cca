"""Build of finplan's one optional C extension (the project's metadata is in pyproject.toml).

``finplan._fastfmt`` formats trajectory CSV rows about 5x faster than the numpy formatter it
speeds up (:mod:`finplan.program.fixedfmt`, the same bytes).  It is optional: where no C compiler
is found the install goes on without it and finplan uses the numpy formatter.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("finplan._fastfmt", ["src/finplan/_fastfmt.c"], optional=True,
                             extra_compile_args=["-O2"]),
                   Extension("finplan._fastgeom", ["src/finplan/_fastgeom.c"], optional=True,
                             extra_compile_args=["-O3", "-ffp-contract=off", "-fno-fast-math"])])

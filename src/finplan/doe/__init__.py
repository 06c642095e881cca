"""finplan.doe: Taguchi experiment design and analysis.

* :mod:`.arrays` - standard orthogonal arrays (:func:`get_array`, :data:`ARRAYS`, :func:`interaction_column`)
* :mod:`.spec` - the ``experiment:`` grammar (:class:`ExperimentSpec`), shared by FACTORS.yaml and recipes
* :mod:`.design` - factors -> run sheet and runs with their recipe overrides (:func:`make_design`,
  :func:`smallest_array`, :func:`outer_array`, :func:`level_label`)
* :mod:`.snr` - Minitab's S/N ratios
* :mod:`.anova` - level-sum ANOVA, pooling, pure SS, percent contribution
* :mod:`.predict` - optimum, prediction and Taguchi's confidence interval
* :mod:`.analysis` - the whole chain on a results table (:func:`analyze`)
* :mod:`.plots` - main-effects and interaction plots (matplotlib, optional)

Nothing is imported here until a name is used; pandas, scipy and statsmodels load when used.
"""

from __future__ import annotations

import importlib
from typing import Any

#: each public name -> the submodule that defines it, imported on first use (PEP 562), so that
#: ``finplan.doe.spec`` (which every recipe load needs) does not pull in the analysis and design code
_WHERE = {"Analysis": "analysis", "analyze": "analysis", "read_results": "analysis",
          "ARRAYS": "arrays", "OrthogonalArray": "arrays", "get_array": "arrays", "interaction_column": "arrays",
          "Design": "design", "DesignRun": "design", "Factor": "design", "level_label": "design",
          "load_factor_file": "design", "make_design": "design", "outer_array": "design",
          "smallest_array": "design", "GOALS": "snr", "sn_ratio": "snr", "ExperimentSpec": "spec"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = ["ARRAYS", "Analysis", "Design", "DesignRun", "ExperimentSpec", "Factor", "GOALS", "OrthogonalArray",
           "analyze", "get_array", "interaction_column", "level_label", "load_factor_file", "make_design",
           "outer_array", "read_results", "smallest_array", "sn_ratio"]

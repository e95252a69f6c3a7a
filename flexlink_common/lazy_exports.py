"""A package's public names loaded on first use (PEP 562), not when the package is imported.

``flexlink_model``, ``flexlink_control`` and ``flexlink_sim`` re-export their main classes at
package level. Imported eagerly, those re-exports made every process that needs one light
module of a package (a table of presets, the controller kinds) import all of it: the
integrator's and the observer's numba kernels, scipy.linalg: 0.6-0.7 CPU s per process start
(docs/performance.md, "Start-up").
"""
from __future__ import annotations

import importlib
from typing import Callable, Mapping

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: Mapping[str, str],
                 namespace: dict) -> tuple[Callable[[str], object], Callable[[], list]]:
    """``(__getattr__, __dir__)`` for package ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : mapping of str to str
        Public name -> the submodule (relative to ``package``) that defines it.
    namespace : dict
        The package's ``globals()``: a name, once loaded, is stored there, so the next access
        is an ordinary attribute.
    """
    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{exports[name]}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__

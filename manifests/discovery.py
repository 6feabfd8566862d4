"""Finding per-stage modules by scanning a package: ``<package>.<name>.<module>`` for every subpackage
``<name>`` (a directory with an ``__init__.py``) that holds a module ``<module>``.

The built-in stages are the subpackages of ``stages`` with a ``stage`` module, and their manifest schemas
the ``schema`` modules beside them; a new built-in stage is a new package there, listed nowhere else.
Scanning imports only ``package`` itself (``stages`` is a namespace package: nothing runs).
"""

from __future__ import annotations

import importlib
import pkgutil

#: The package whose subpackages are the built-in stages.
BUILTIN_PACKAGE = "stages"


def find_modules(package: str, module: str) -> list[str]:
    """Dotted names ``<package>.<name>.<module>`` of the subpackages of ``package`` that hold ``module``,
    alphabetically by ``<name>``; neither the subpackages nor the modules are imported."""
    pkg = importlib.import_module(package)
    found = []
    for info in pkgutil.iter_modules(pkg.__path__, prefix=f"{package}."):
        if not info.ispkg:
            continue
        spec = info.module_finder.find_spec(info.name)
        locations = spec.submodule_search_locations if spec is not None else None
        if locations and any(m.name == module for m in pkgutil.iter_modules(locations)):
            found.append(f"{info.name}.{module}")
    return sorted(found)

"""The methods a run can train: whatever the method packages register (``rlcore/registry.py``).

The harness imports the method packages, never a method module by name; each package's
``__init__`` imports its modules, whose ``@register_method`` and ``@config_section`` decorators
fill the registry. Methods are listed package by package (REPlan and its ablations, then the
baselines), by name within a package.
"""

from __future__ import annotations

import importlib

from rlcore.errors import ConfigError
from rlcore.registry import MethodInfo, registered_methods, registered_sections

METHOD_PACKAGES = ("replan", "baselines")

for _package in METHOD_PACKAGES:
    importlib.import_module(_package)


def _package_rank(info: MethodInfo) -> tuple[int, str]:
    package = info.cls.__module__.split(".")[0]
    return (METHOD_PACKAGES.index(package) if package in METHOD_PACKAGES else len(METHOD_PACKAGES), info.name)


METHOD_INFO: dict[str, MethodInfo] = {info.name: info for info in sorted(registered_methods().values(), key=_package_rank)}
METHODS: tuple[str, ...] = tuple(METHOD_INFO)
SECTIONS: dict[str, type] = registered_sections()


def drm_methods() -> tuple[str, ...]:
    """The methods that train a DRM (``drm_init_from`` applies to them)."""
    return tuple(name for name, info in METHOD_INFO.items() if info.trains_drm)


def method_info(name: str) -> MethodInfo:
    """The registered method ``name``, or a ConfigError that lists the known ones."""
    if name not in METHOD_INFO:
        raise ConfigError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    return METHOD_INFO[name]

"""Methods and the config sections they read, registered next to their classes.

As ManiSkill's ``@register_env``: a method module declares its name and traits with
``@register_method`` beside its class, and a config section with ``@config_section`` beside its
dataclass. The run harness builds ``RunConfig`` and each run's method from what is registered
here, so neither the config nor the training loop imports a method by name, and adding a method
is adding one module to ``replan/`` or ``baselines/`` (and one import line in that package's
``__init__``).

The traits are what the harness and the studies must know of a method without importing it:

- ``trains_drm``: it trains a DRM, so ``drm_init_from`` can start that DRM from another run's;
- ``drm_state_latent``: its state latent is DRM's z^{ro,m} + z^{obj,where} (the report's DRM
  columns apply);
- ``curiosity``: False for the ablations without the curiosity module (``curiosity_enabled`` is
  false and cannot be set true);
- ``robot_branch``: False for DR-GRL (``drm.robot_branch`` is false and cannot be set true);
- ``vae_latent_dim``: the method's own default ``vae.latent_dim`` (None: ``VAEConfig``'s);
- ``representations``: what it can learn from (``rlcore.method.REPRESENTATIONS``), its default
  first; a run with another is refused. ``@register_variant(name, representation)`` adds one,
  with the class that learns from it (REPlan, LEAP and RIS on the true state are subclasses
  that swap the representation: ``MethodInfo.class_for``);
- ``her``: its own default (future_p, generated_p) of HER's relabelling (None: the run config's).
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class MethodInfo:
    name: str
    cls: type
    trains_drm: bool = False
    drm_state_latent: bool = False
    curiosity: bool = True
    robot_branch: bool = True
    vae_latent_dim: int | None = None
    representations: tuple[str, ...] = ("images",)
    her: tuple[float, float] | None = None
    variants: tuple[tuple[str, type], ...] = ()  # (representation, class) added by register_variant

    def class_for(self, representation: str) -> type:
        """The class that learns from ``representation`` (``cls`` for the ones it declares itself)."""
        return dict(self.variants).get(representation, self.cls)


_METHODS: dict[str, MethodInfo] = {}
_SECTIONS: dict[str, type] = {}


def register_method(name: str, **traits):
    """Class decorator: ``cls`` is the method ``--method name``; ``traits`` are ``MethodInfo``'s."""

    def decorate(cls: type) -> type:
        if name in _METHODS and _METHODS[name].cls is not cls:
            raise ValueError(f"two methods are registered as {name!r}: {_METHODS[name].cls.__qualname__} "
                             f"and {cls.__qualname__}")
        cls.name = name
        _METHODS[name] = MethodInfo(name=name, cls=cls, **traits)
        return cls

    return decorate


def register_variant(name: str, representation: str):
    """Class decorator: ``cls`` is method ``name`` learning from ``representation`` (registered
    after the method itself, whose traits it shares)."""

    def decorate(cls: type) -> type:
        if name not in _METHODS:
            raise ValueError(f"{cls.__qualname__} is a variant of {name!r}, which is not registered (yet)")
        info = _METHODS[name]
        if representation in info.representations and info.class_for(representation) is not cls:
            raise ValueError(f"{name!r} already learns from {representation} ({info.class_for(representation).__qualname__})")
        cls.name = name
        _METHODS[name] = replace(info, representations=tuple(dict.fromkeys((*info.representations, representation))),
                                 variants=(*info.variants, (representation, cls)))
        return cls

    return decorate


def config_section(name: str):
    """Dataclass decorator: ``cls`` is the ``name:`` section of every run's config (its defaults
    are the section's defaults; ``--config`` overrides edit it field by field)."""

    def decorate(cls: type) -> type:
        if name in _SECTIONS and _SECTIONS[name] is not cls:
            raise ValueError(f"two config sections are registered as {name!r}: {_SECTIONS[name].__qualname__} "
                             f"and {cls.__qualname__}")
        _SECTIONS[name] = cls
        return cls

    return decorate


def registered_methods() -> dict[str, MethodInfo]:
    """Every registered method by name, in registration order."""
    return dict(_METHODS)


def registered_sections() -> dict[str, type]:
    """Every registered config section by name, in registration order."""
    return dict(_SECTIONS)

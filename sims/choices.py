"""The simulators and SAPIEN's simulation backends, named once for the whole project; the CLI,
the run config and the backends read and check them here."""

from __future__ import annotations

SIMULATORS = ("pybullet", "sapien")
SAPIEN_SIM_BACKENDS = ("physx_cpu", "physx_cuda")  # ManiSkill's CPU and GPU PhysX
SIM_BACKEND_CHOICES = ("auto", *SAPIEN_SIM_BACKENDS)  # auto: physx_cuda where torch sees a CUDA GPU


def check_simulator(sim: str, role: str = "simulator") -> str:
    """``sim`` if it names a simulator, else a ValueError naming the choices."""
    if sim not in SIMULATORS:
        raise ValueError(f"unknown {role} {sim!r}; choose one of {', '.join(SIMULATORS)}")
    return sim


def check_sim_backend(sim_backend: str, choices: tuple[str, ...] = SIM_BACKEND_CHOICES, role: str = "sim_backend") -> str:
    """``sim_backend`` if it is one of ``choices``, else a ValueError naming them."""
    if sim_backend not in choices:
        raise ValueError(f"unknown {role} {sim_backend!r}; choose one of {', '.join(choices)}")
    return sim_backend

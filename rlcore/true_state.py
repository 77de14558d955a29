"""The true state as a method's latent (``representation: state``): what DRM's latent stands for,
read from the simulator instead of learned from images.

REPlan, LEAP and RIS on the true state keep everything of theirs (planner, REM or TDM,
curiosity, subgoal policy, TD3 + HER) and swap only the representation. The latent is the state
vector's entries in DRM's layout (``EnvSpec.state_latent_indices``): the robot part (the end
effector's position and the finger opening, what z^{ro,m} encodes) and each movable object's
position (what z^{obj,where} encodes), without quaternions, offsets or velocities. So a comparison
with the image runs changes the representation only, and the planners search a space of
positions, as they do over DRM's latent.

Choice where nothing prescribes one: each coordinate is standardised by the mean and standard
deviation of the random-exploration states (floored at ``MIN_STD``, 1 cm, so a coordinate that
exploration never moves, such as a puck's height, is not blown up). The standardised latent
then has the VAE latent's scale, so LEAP's prior term and RIS's and LEAP's prior-sampled goals,
N(0, I), mean "a typical explored state" here as they do in the VAE's latent space; REPlan scales
it further by parts, as it scales DRM's latent (``replan/agent.py``, ``latent_scaling``).
"""

from __future__ import annotations

import numpy as np
import torch

from rlcore.method import EnvSpec

MIN_STD = 0.01  # metres (or the finger opening's units): the floor of a coordinate's standard deviation
ROBOT_DIMS = 4  # end effector x, y, z and the finger opening


class TrueStateLatent:
    """Standardised positions from the state vector; ``fit`` on exploration states, then ``encode``."""

    def __init__(self, spec: EnvSpec):
        if not spec.state_latent_indices:
            raise ValueError("the true state's latent needs EnvSpec.state_latent_indices (representation: state)")
        self.indices = np.asarray(spec.state_latent_indices, dtype=np.int64)
        self.dim = len(self.indices)
        self.mean = np.zeros(self.dim, dtype=np.float32)
        self.std = np.ones(self.dim, dtype=np.float32)

    @property
    def parts(self) -> list[slice]:
        """The robot part, then each object's position (3 each), as DRM's z^{ro,m} and z^{obj,where}."""
        return [slice(0, ROBOT_DIMS), *[slice(i, i + 3) for i in range(ROBOT_DIMS, self.dim, 3)]]

    def fit(self, states: np.ndarray) -> dict[str, float]:
        """The exploration states' per-coordinate mean and (floored) standard deviation."""
        positions = np.asarray(states, dtype=np.float64)[:, self.indices]
        self.mean = positions.mean(0).astype(np.float32)
        self.std = np.maximum(positions.std(0), MIN_STD).astype(np.float32)
        return {"state/exploration_states": float(len(positions)),
                "state/floored_coordinates": float(np.sum(positions.std(0) < MIN_STD))}

    def encode(self, states: np.ndarray) -> np.ndarray:
        """State vectors (..., state_dim) -> standardised latents (..., dim)."""
        return ((np.asarray(states, dtype=np.float32)[..., self.indices] - self.mean) / self.std).astype(np.float32)

    def decode(self, latents: np.ndarray, scale: np.ndarray | float = 1.0) -> np.ndarray:
        """``encode``'s latents (times a method's per-coordinate ``scale``) -> the state coordinates
        they stand for (..., dim): end effector xyz, finger opening, each object's xyz."""
        return np.asarray(latents)[..., : self.dim] / scale * self.std + self.mean

    def state_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.std = np.asarray(state["mean"]), np.asarray(state["std"])


class TrueStateRepresentation:
    """The mixin LEAP and RIS take on the true state in place of ``rlcore.vae.VAERepresentation``:
    the same hooks (``_init_representation``, ``fit_representation``, ``finish_representation``,
    ``encode``, ``_representation_state``), with ``TrueStateLatent`` for the VAE. Nothing is
    trained before RL; the exploration states give the standardisation and are kept as
    ``exploration_latents``."""

    learns_representation = False  # the exploration episodes still run (Method.explores_first)

    def _init_representation(self, config, spec: EnvSpec, seed: int) -> None:
        self.config, self.spec = config, spec
        torch.manual_seed(seed)
        self.true_state = TrueStateLatent(spec)
        self.latent_dim = self.true_state.dim
        self.exploration_latents = np.zeros((0, self.latent_dim), dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self.frozen = False

    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """Nothing to train: the latent is read from the state."""
        return {}

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Standardise by the exploration states (``images`` holds them) and keep their latents."""
        metrics = self.true_state.fit(images)
        self.frozen = True
        self.exploration_latents = self.encode(images)
        return metrics

    def encode(self, images: np.ndarray) -> np.ndarray:
        return self.true_state.encode(images)

    def _representation_state(self) -> dict:
        return {"true_state": self.true_state.state_dict(), "exploration_latents": self.exploration_latents,
                "rng": self.rng.bit_generator.state, "frozen": self.frozen}

    def _load_representation_state(self, state: dict) -> None:
        self.true_state.load_state_dict(state["true_state"])
        self.exploration_latents = state["exploration_latents"]
        self.rng.bit_generator.state = state["rng"]
        self.frozen = bool(state["frozen"])

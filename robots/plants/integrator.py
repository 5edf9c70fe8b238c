"""Single-integrator robot (eq. 1): x_dot = u, integrated exactly over a held command."""

from __future__ import annotations

from typing import Any

import numpy as np


class SingleIntegrator:
    """A point robot whose velocity is the command.

    position: (dims,) [m]; ``noise`` is the standard deviation [m] of Gaussian
    localization noise added to each measurement (0 gives exact measurements);
    ``velocity_noise`` is the standard deviation [m/s] of a Gaussian velocity
    disturbance held over each command (the robot does not move exactly as told:
    the others can only learn of it through communication).
    """

    capabilities: frozenset[str] = frozenset()

    def __init__(self, position: np.ndarray, *, noise: float = 0.0, velocity_noise: float = 0.0,
                 rng: np.random.Generator | None = None) -> None:
        self.position = np.array(position, dtype=float)
        self.dims = int(self.position.shape[0])
        self.noise = float(noise)
        self.velocity_noise = float(velocity_noise)
        self._rng = rng if rng is not None else np.random.default_rng(0)

    def measure(self) -> np.ndarray:
        if self.noise > 0.0:
            return self.position + self._rng.normal(0.0, self.noise, self.dims)
        return self.position.copy()

    def apply(self, command: np.ndarray, dt: float) -> None:
        v = np.asarray(command, dtype=float)
        if self.velocity_noise > 0.0 and dt > 0.0:
            v = v + self._rng.normal(0.0, self.velocity_noise, self.dims)
        self.position += dt * v

    def truth(self) -> dict[str, Any]:
        return {"position": self.position.copy(), "heading": None}

    def close(self) -> None:
        pass

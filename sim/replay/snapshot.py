"""A rendered frame of the moment the robot takes the object: an observer of a replay that
saves PyBullet's TinyRenderer image (headless) once the transfer has happened."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["TransferSnapshot"]

#: The camera, relative to the object at the transfer (m, task frame): beside the exchange,
#: a little above, looking at the two hands.
EYE_OFFSET_M = (0.75, -0.15, 0.30)
#: How long after the transfer (s) the frame is taken: both hands still on the object.
DELAY_S = 0.05


class TransferSnapshot:
    """Save one ``width x height`` PNG at ``path`` shortly after the transfer; ``written`` is
    the path once it has been."""

    def __init__(self, path, width: int = 960, height: int = 720):
        self.path, self.width, self.height = Path(path), width, height
        self.written: Path | None = None

    def tick(self, t: float, follower) -> None:
        monitor = follower.monitor
        if self.written is not None or monitor is None or math.isnan(monitor.transfer_t):
            return
        if t < monitor.transfer_t + DELAY_S:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        scene = follower.scene
        target = scene.object_position()
        image = scene.render(self.width, self.height, eye=target + np.asarray(EYE_OFFSET_M),
                             target=target)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        plt.imsave(self.path, image)
        self.written = self.path

"""The one controller contract: whatever drives the character (a PPO expert, a behaviour-cloned
policy) is driven the same way by the sandbox, the evaluator and the collector.

    controller.reset(n, seed)            # n episodes stepped together: clear histories
    targets = controller.act(rows)       # (N, 28) absolute PD targets (rad), once per step
    controller.restart(i)                # episode i of the batch starts anew (its history cleared)

``rows`` are the tracking simulator's ``state_rows()``: the state, the reference ahead, the
push flag and the phase, as the dataset stores them; each controller computes its own
observation from them. A controller also says what it was trained on and how its simulator
is set up:

    controller.clips        the references it tracks (its training clips)
    controller.tracking     the ``TrackingConfig`` to simulate it with
    controller.uses_prompt  whether it follows a text prompt (``set_prompt``) and no reference
    controller.tracks_any   whether it observes only the reference ahead (no clip phase, no
                            prompt), so any clip, stitched sequence or imported file is a
                            reference it can be given
    controller.action_scale rad per unit of action noise (its experts' action unit)
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from pdp.sim.tracking import TrackingConfig


class Controller(Protocol):
    clips: list[str]
    tracking: TrackingConfig
    uses_prompt: bool
    tracks_any: bool
    action_scale: float

    def reset(self, n: int = 1, seed: int = 0) -> None: ...

    def act(self, rows: dict[str, np.ndarray]) -> np.ndarray: ...

    def restart(self, i: int) -> None: ...

"""The foot landings a push checkpoint was trained on, carried in the checkpoint.

For each in-distribution push condition (direction from the facing x magnitude, see
``pdp.eval.runner.push_plan``), every foot landing within 2 s after the push of the push
expert rolled out under the collection's action noise: what a policy behaviour-cloned from
that expert saw, and the ground truth of FPC. ``pdp contacts CKPT`` stores it under the
checkpoint's ``"contacts"`` key (plain lists: it still loads with ``weights_only=True``); the
sandbox overlays the condition nearest the last push on its contact plot.
"""

from __future__ import annotations

from pathlib import Path

from pdp.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_atomic
from pdp.eval.runner import ID_DIRECTIONS_DEG, ID_FRACTIONS, run_episodes
from pdp.expert.checkpoint import EXPERT_FORMAT
from pdp.expert.config import ExpertConfig
from pdp.policy.checkpoint import FORMAT as POLICY_FORMAT
from pdp.policy.controller import load_controller


def contact_distribution(expert: str | Path, *, episodes: int = 64, noise: float = 0.1, seconds: float = 8.0,
                         seed: int = 1000) -> dict:
    """Landings (foot, forward, left, seconds after the push) per id push condition of ``expert``."""
    controller = load_controller(expert)
    traj = run_episodes(controller, clips=list(controller.clips), episodes=episodes, seconds=seconds, seed=seed,
                        action_noise=noise, pushes="id")
    conditions = []
    for f in ID_FRACTIONS:
        for d in ID_DIRECTIONS_DEG:
            pts = [[foot, x, y, t] for tr in traj if tr.condition == (d, f) for foot, x, y, t in tr.touchdowns]
            conditions.append({"direction_deg": float(d), "fraction": float(f), "points": pts})
    return {"source": str(expert), "noise": float(noise), "episodes": int(episodes), "conditions": conditions}


def _push_expert(ck: dict, path: Path) -> str | Path:
    """The expert whose landings ``ck`` learnt from: itself (a push expert) or its data's push expert."""
    if ck.get("format") == EXPERT_FORMAT:
        if ExpertConfig.from_dict(ck["config"]).tracking.push.enabled:
            return path
        raise CheckpointError(f"{path}: an expert trained without pushes has no push landings to carry")
    for expert in ck.get("dataset_meta", {}).get("experts", []):
        try:
            e = load_checkpoint(expert, expect=EXPERT_FORMAT)
        except CheckpointError:
            continue
        if ExpertConfig.from_dict(e["config"]).tracking.push.enabled:
            return expert
    raise CheckpointError(f"{path}: none of the experts its data came from was trained with pushes "
                          "(or their files are not here); nothing to carry")


def attach_contacts(path: str | Path, *, episodes: int = 64, seed: int = 1000) -> dict:
    """Compute the landing distribution of ``path``'s push expert and store it in ``path``."""
    path = Path(path)
    ck = load_checkpoint(path, expect=(EXPERT_FORMAT, POLICY_FORMAT))
    noise = float(ck.get("dataset_meta", {}).get("noise", 0.1))
    ck["contacts"] = contact_distribution(_push_expert(ck, path), episodes=episodes, noise=noise, seed=seed)
    save_atomic(ck, path)
    return ck["contacts"]


def read_contacts(path: str | Path) -> dict | None:
    """The landing distribution a checkpoint file carries, or None."""
    try:
        return carried_contacts(read_checkpoint(path))
    except CheckpointError:
        return None


def carried_contacts(ck: dict) -> dict | None:
    """The landing distribution in a checkpoint's contents ``ck``, or None."""
    c = ck.get("contacts")
    return c if isinstance(c, dict) and isinstance(c.get("conditions"), list) else None


def nearest_condition(contacts: dict, direction_deg: float, fraction: float) -> dict | None:
    """The carried condition closest to a push (direction from the facing, fraction of body weight)."""
    conds = contacts.get("conditions") or []
    if not conds:
        return None

    def gap(c: dict) -> float:
        turn = abs((c["direction_deg"] - direction_deg + 180.0) % 360.0 - 180.0) / 90.0
        return turn + abs(c["fraction"] - fraction) / 0.075

    return min(conds, key=gap)


def as_points(condition: dict) -> list[tuple[str, float, float, float]]:
    return [(str(f), float(x), float(y), float(t)) for f, x, y, t in condition["points"]]


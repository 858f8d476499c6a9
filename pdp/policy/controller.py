"""Behaviour-cloned policies behind the controller contract (``pdp.sim.controller``), and the
loader that gives the controller of any checkpoint: an expert or a policy.

A policy observes the simulator's rows through its task's observation space
(``pdp.data.observations``) and predicts absolute PD targets. A text policy also follows a
prompt (``set_prompt``): the prompt is taken as its nearest training caption (cosine of the
text embeddings), each distinct text embedded once with the checkpoint's text encoder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pdp.checkpoint import CheckpointError, load_checkpoint, read_checkpoint
from pdp.data.observations import observation
from pdp.expert.checkpoint import EXPERT_FORMAT, expert_file
from pdp.expert.controller import ExpertController
from pdp.policy.checkpoint import FORMAT as POLICY_FORMAT
from pdp.policy.checkpoint import policy_from
from pdp.policy.policy import SequencePolicy
from pdp.policy.text import caption_pairs, check_encoder, text_encoder
from pdp.sim.tracking import DEFAULT_ACTION_SCALE, TrackingConfig


class PolicyController:
    """A policy checkpoint for a batch of episodes stepped together (one batched prediction per
    step, behind ``SequencePolicy``'s history and action queue)."""

    def __init__(self, path: str | Path, *, contents: dict | None = None, snap_prompts: bool = True,
                 predictor=None, **predict_kwargs) -> None:
        """``contents``: the file's dict when the caller read it already (else it is read)."""
        ck = load_checkpoint(path, expect=POLICY_FORMAT) if contents is None else contents
        self.model, _ = policy_from(ck, path)
        self.path = str(path)
        self.task_name = ck["task"]
        meta = ck["dataset_meta"]
        self.clips = list(meta["clips"])
        self.captions = {c: list(meta.get("captions", {}).get(c, [])) for c in self.clips}
        self.tracking = TrackingConfig()  # whoever drives it pushes; no random pushes
        self.action_scale = DEFAULT_ACTION_SCALE  # the unit of action noise: its experts'
        self.predict_kwargs = predict_kwargs
        steps = predict_kwargs.get("steps")
        trained = getattr(getattr(self.model, "diffusion", None), "train_steps", None)
        if steps is not None and trained is not None and not 1 <= int(steps) <= trained:
            raise CheckpointError(f"{path}: sampling steps {steps} out of range: this policy was trained with "
                                  f"{trained} diffusion steps, so sample it in 1 to {trained}")
        self.guidance = float(predict_kwargs.get("guidance", (ck.get("diffusion") or {}).get("guidance", 1.0)))
        """The classifier-free guidance scale the policy samples with (1: none)."""
        dropped = ((ck.get("train") or {}).get("config") or {}).get("text_dropout", 0.0)
        if self.guidance != 1.0 and ck["policy"] != "diffusion":
            raise CheckpointError(f"{path}: guidance steers a diffusion policy's denoising; this is a "
                                  f"{ck['policy']} policy")
        if self.guidance != 1.0 and not dropped:
            raise CheckpointError(f"{path}: guidance {self.guidance:g} needs a text policy trained with "
                                  "--text-dropout (its null-caption prediction was never trained); use 1")
        self.predictor = predictor  # computes the predictions (default: the model; ``SequencePolicy``)
        self.policy: SequencePolicy | None = None
        self.uses_prompt = self.task_name == "text"
        self.tracks_any = self.task_name == "track"  # it observes the reference ahead, no clip phase
        self.prompt, self._encoder, self._embeddings = "", None, {}
        self.snap_prompts, self._caption_table = snap_prompts, None
        if self.uses_prompt:
            self._encoder_info = ck["text_encoder"]
            self.caption_pairs = caption_pairs(self.clips, self.captions)
            self.prompt = self.default_prompt()
            self.prompt_clip, self.taken_as = self.caption_pairs[0]
            """The clip and the text that condition the policy: the training caption nearest to
            the prompt, or with ``snap_prompts`` off the prompt itself."""

    # ----------------------------------------------------------------------------- prompts
    def default_prompt(self) -> str:
        return self.caption_pairs[0][1]

    def _encode(self, prompt: str) -> np.ndarray:
        if self._encoder is None:
            self._encoder = text_encoder(self._encoder_info.get("spec", "minilm"))
            check_encoder(self._encoder_info, self._encoder, self.path)
        if prompt not in self._embeddings:
            self._embeddings[prompt] = self._encoder.encode([prompt])[0]
        return self._embeddings[prompt]

    def caption_for(self, prompt: str) -> tuple[str, str]:
        """(clip, caption): the training caption whose text embedding is nearest (cosine) to the
        prompt's. The prompt itself when it is one of them."""
        if self._caption_table is None:
            emb = np.stack([self._encode(t) for _, t in self.caption_pairs])
            self._caption_table = emb / np.linalg.norm(emb, axis=1, keepdims=True)
        e = self._encode(prompt)
        return self.caption_pairs[int(np.argmax(self._caption_table @ (e / max(np.linalg.norm(e), 1e-12))))]

    def nearest_clips(self, prompt: str) -> list[tuple[str, float]]:
        """Every clip with the cosine of its training caption nearest to the prompt, best first."""
        self.caption_for(prompt)  # builds the caption table
        e = self._encode(prompt)
        cos = self._caption_table @ (e / max(np.linalg.norm(e), 1e-12))
        best: dict[str, float] = {}
        for (clip, _), c in zip(self.caption_pairs, cos):
            best[clip] = max(best.get(clip, -1.0), float(c))
        return sorted(best.items(), key=lambda kv: -kv[1])

    def caption_margin(self, prompt: str) -> float:
        """How clearly the prompt names one clip: the cosine of its nearest training caption
        minus that of the nearest caption of any other clip (near 0: the prompt is ambiguous
        between two skills)."""
        ranked = self.nearest_clips(prompt)
        return ranked[0][1] - ranked[1][1] if len(ranked) > 1 else 1.0

    def set_prompts(self, prompts: list[str]) -> None:
        """One prompt per episode of the batch (``reset(n)``'s n), each taken as its nearest
        training caption as ``set_prompt``; ``prompt_clips`` and ``taken_as_each`` say how."""
        if self.policy is None:
            raise ValueError("reset the controller with the batch size before setting its prompts")
        taken = [self.caption_for(p or self.default_prompt()) for p in prompts]
        self.prompt_clips = [c for c, _ in taken]
        self.taken_as_each = [cap if self.snap_prompts else (p or self.default_prompt())
                              for (_, cap), p in zip(taken, prompts)]
        self.policy.set_text(np.stack([self._encode(t) for t in self.taken_as_each]))

    def set_prompt(self, prompt: str) -> None:
        """Condition on ``prompt`` from the next step on ("" falls back to the first clip's
        caption): with ``snap_prompts`` through its nearest training caption (the policy saw only
        those; a paraphrase's own embedding lies between them, where it was never trained)."""
        self.prompt = prompt or self.default_prompt()
        if self.uses_prompt:
            self.prompt_clip, caption = self.caption_for(self.prompt)
            self.taken_as = caption if self.snap_prompts else self.prompt
            if self.policy is not None:
                self.policy.set_text(self._encode(self.taken_as))

    # ----------------------------------------------------------------------------- contract
    def reset(self, n: int = 1, seed: int = 0) -> None:
        self.policy = SequencePolicy(self.model, seed=seed, predictor=self.predictor,
                                     **self.predict_kwargs)  # all n envs in one batch
        if self.uses_prompt:
            self.policy.set_text(self._encode(self.taken_as))

    def restart(self, i: int) -> None:
        """Episode ``i`` of the batch starts anew: its observation history is cleared."""
        self.policy.restart(i)

    def act(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        """(N, 28) the PD targets the policy predicts for the rows."""
        return self.policy.act(observation(self.task_name, rows))


def load_controller(path: str | Path, *, contents: dict | None = None,
                    **predict_kwargs) -> ExpertController | PolicyController:
    """The controller of an expert file, a run folder or a policy checkpoint, reading the file
    once (or not at all when ``contents``, its dict, is given); ``predict_kwargs`` (``steps``,
    ``sampler``) set a policy's sampling."""
    path = expert_file(path)
    ck = read_checkpoint(path) if contents is None else contents
    if ck["format"] == EXPERT_FORMAT:
        return ExpertController(path, contents=ck)
    if ck["format"] == POLICY_FORMAT:
        return PolicyController(path, contents=ck, **predict_kwargs)
    raise CheckpointError(f"{path}: a {ck['format']!r} file is neither an expert nor a policy")

"""Batched inference: the sessions of one policy checkpoint share one forward pass per control
tick, as policy servers do.

Each session keeps its own controller (its observation history, action queue, prompt embedding
and random stream: ``SequencePolicy`` draws each episode's initial noise from its own
generator), and only hands the denoising to a ``BatchedPredictor``: the calls that arrive
within ``window_s`` of the first one (sessions tick on one shared clock, ``app.loop``) are
stacked and predicted together (as soon as every session that asked lately is in, at most
``window_s`` after the first), and each caller gets its rows back; a session alone predicts in
its own thread. Each of the shared model's DDIM predictions is one ONNX Runtime call
(``pdp.policy.runtime``). With the deterministic sampler the sandbox uses (DDIM), a session's
actions are those it would compute alone. Sessions that take turns at the interpreter
(``app.loop.Turns``) let their turn go while they wait for their batch.

Measured on one core (``pdp bench sandbox``): see the README's sandbox section.
"""

from __future__ import annotations

import contextlib
import threading
import time
from concurrent.futures import Future
from pathlib import Path

import torch

from pdp.policy.checkpoint import FORMAT as POLICY_FORMAT, policy_from
from pdp.policy.runtime import accelerated

WINDOW_S = 0.012
"""How long a batch waits for more sessions after its first request (s) at most: sessions on the
shared clock ask one after another as each gets the interpreter (8 sessions over ~10 ms). A batch
closes as soon as every session that asked within the last ``RECENT_S`` is in it, and a session
alone predicts in its own thread. With 4 ms, 8 sessions of ``text.pt`` met 3.6 to a pass and
kept 0.91-0.93 of real time; with 12 ms, 5.6 to a pass and 0.98-0.99."""

RECENT_S = 1.0


class BatchedPredictor:
    """``predict`` (``model.predict``'s signature) from any thread; one thread runs the batches."""

    def __init__(self, model, *, window_s: float = WINDOW_S, name: str = "inference", turns=None) -> None:
        """``turns``: the server's ``app.loop.Turns``; a caller waiting for its batch lets its turn go."""
        self.model = model.eval()
        self._turns = turns
        self.window_s = window_s
        self._pending: list[tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, dict, Future]] = []
        self._cv = threading.Condition()
        self._stop = False
        self.batches, self.rows = 0, 0  # how many forward passes served how many rows (for /api/health)
        self._callers: dict[int, float] = {}  # thread -> when it last asked: who a batch waits for
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def predict(self, obs: torch.Tensor, text: torch.Tensor | None = None, *, noise: torch.Tensor | None = None,
                generator: torch.Generator | None = None, **kwargs) -> torch.Tensor:
        """The caller's rows of the next batch (``generator`` stays the caller's: DDIM does not
        draw from it; ``noise`` carries the caller's own draw)."""
        fut: Future = Future()
        me, now = threading.get_ident(), time.perf_counter()
        with self._cv:
            if self._stop:
                raise RuntimeError("the inference thread has stopped")
            self._callers[me] = now
            alone = not self._pending and all(k == me or now - t >= RECENT_S for k, t in self._callers.items())
            if not alone:
                self._pending.append((obs, text, noise, kwargs, fut))
                self._cv.notify()
        if alone:  # nobody to batch with: predict here, without the hand-over to the inference thread
            with torch.no_grad():
                out = self.model.predict(obs, text, noise=noise, **kwargs)
            self.batches += 1
            self.rows += len(obs)
            return out
        with self._turns.released() if self._turns is not None else contextlib.nullcontext():
            return fut.result()  # with turns: the other sessions ask meanwhile, and the batch fills

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        torch.set_num_threads(1)
        while True:
            with self._cv:
                while not self._pending and not self._stop:
                    self._cv.wait()
                if self._stop and not self._pending:
                    return
                now = time.perf_counter()
                self._callers = {k: t for k, t in self._callers.items() if now - t < RECENT_S}
                deadline = now + self.window_s
                # Close the batch when every session that asked lately is in it, else at the deadline.
                while (not self._stop and len(self._pending) < len(self._callers)
                       and (left := deadline - time.perf_counter()) > 0):
                    self._cv.wait(left)
                batch, self._pending = self._pending, []
            # One pass per distinct sampling setting (every session of a checkpoint uses the same).
            groups: dict[tuple, list] = {}
            for item in batch:
                groups.setdefault(tuple(sorted(item[3].items())), []).append(item)
            for kwargs, items in groups.items():
                self._serve(items, dict(kwargs))

    def _serve(self, items: list, kwargs: dict) -> None:
        try:
            obs = torch.cat([o for o, *_ in items])
            texts = [t for _, t, *_ in items]
            text = None if texts[0] is None else torch.cat(texts)
            noises = [n for _, _, n, *_ in items]
            noise = None if noises[0] is None else torch.cat(noises)
            with torch.no_grad():
                out = self.model.predict(obs, text, noise=noise, **kwargs)
        except BaseException as e:  # every caller hears it, none hangs
            for *_, fut in items:
                fut.set_exception(e)
            return
        self.batches += 1
        self.rows += len(obs)
        start = 0
        for o, *_, fut in items:
            fut.set_result(out[start:start + len(o)])
            start += len(o)


class Predictors:
    """A server's ``BatchedPredictor`` of each policy checkpoint, made when a session first
    needs it (``predictor(path)``: None for an expert, whose small network each session runs)."""

    def __init__(self, contents, *, window_s: float = WINDOW_S, turns=None) -> None:
        """``contents(path)``: the checkpoint file's dict (read once per server); ``turns``: the
        server's ``app.loop.Turns`` (``BatchedPredictor``)."""
        self._contents, self.window_s, self._turns = contents, window_s, turns
        self._by_path: dict[str, BatchedPredictor] = {}
        self._lock = threading.Lock()

    def predictor(self, path: str | Path):
        ck = self._contents(path)
        if ck.get("format") != POLICY_FORMAT:
            return None
        key = str(Path(path).resolve())
        with self._lock:
            if key not in self._by_path:
                model, _ = policy_from(ck, path)
                self._by_path[key] = BatchedPredictor(accelerated(model), window_s=self.window_s, turns=self._turns,
                                                      name=f"inference-{Path(path).stem}")
            return self._by_path[key].predict

    def stats(self) -> dict[str, dict]:
        """Per checkpoint: forward passes, rows, and rows per pass (sessions served together)."""
        with self._lock:
            return {Path(k).stem: {"batches": b.batches, "rows": b.rows,
                                   "rows_per_batch": b.rows / b.batches if b.batches else 0.0}
                    for k, b in self._by_path.items()}

    def close(self) -> None:
        with self._lock:
            for b in self._by_path.values():
                b.close()
            self._by_path.clear()

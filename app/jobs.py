"""Long work off the request path: a job runs in the background while its route answers at once.

``JobRunner.submit`` queues a piece of work (an MP4 render) and returns its ``Job``; one worker
thread runs the jobs in turn, so renders never take more than one core from the sessions. The
work reports progress (0 to 1) through the callback it is given; a client polls the job (``GET
/api/jobs/ID``) and downloads the result once it is done.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import secrets
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)

Work = Callable[[Callable[[float], None]], Path]  # work(progress) -> the file it wrote


@dataclasses.dataclass
class Job:
    id: str
    kind: str  # what it makes, e.g. "mp4"
    key: str  # what it makes it of, e.g. a recording id
    status: str = "queued"  # queued, running, done, failed
    progress: float = 0.0
    error: str | None = None
    result: Path | None = None

    @property
    def active(self) -> bool:
        return self.status in ("queued", "running")


class JobRunner:
    """Runs submitted jobs one at a time in a thread of its own; remembers the last ``keep``."""

    def __init__(self, *, keep: int = 200, expected: tuple[type[Exception], ...] = (ValueError, OSError)) -> None:
        self.keep, self.expected = keep, expected
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._lock = threading.Lock()
        self._queue: queue.Queue[tuple[Job, Work] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="jobs", daemon=True)
        self._thread.start()

    def submit(self, kind: str, key: str, work: Work) -> Job:
        """The job making ``kind`` of ``key``: the one queued, running or done already (its file still
        there), else a new one queued."""
        with self._lock:
            for job in reversed(self._jobs.values()):
                if (job.kind, job.key) == (kind, key) and (job.active or (job.result and job.result.exists())):
                    return job
            job = Job(secrets.token_hex(6), kind, key)
            self._jobs[job.id] = job
            while len(self._jobs) > self.keep:
                oldest = next(iter(self._jobs))
                if self._jobs[oldest].active:
                    break
                self._jobs.pop(oldest)
        self._queue.put((job, work))
        return job

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            return self._jobs.get(job_id)

    def latest(self, kind: str, key: str) -> Job | None:
        """The newest job making ``kind`` of ``key``, if any."""
        with self._lock:
            return next((j for j in reversed(self._jobs.values()) if (j.kind, j.key) == (kind, key)), None)

    def close(self, timeout: float = 5.0) -> None:
        """Stop after the job in progress (queued ones are dropped)."""
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        self._queue.put(None)
        self._thread.join(timeout=timeout)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            job, work = item
            job.status = "running"

            def progress(fraction: float, job: Job = job) -> None:
                job.progress = min(1.0, max(job.progress, float(fraction)))

            try:
                job.result = work(progress)
                job.progress, job.status = 1.0, "done"
            except self.expected as e:
                job.error, job.status = str(e), "failed"
            except Exception as e:  # noqa: BLE001 -- a failed job must not end the worker
                log.exception("job %s (%s of %s) failed", job.id, job.kind, job.key)
                job.error, job.status = f"{type(e).__name__}: {e}", "failed"


def submit_mp4(jobs: JobRunner, store, recording_id: str) -> Job:
    """The job rendering recording ``recording_id`` as MP4 (``RecordingStore.render_mp4``)."""
    store.path(recording_id)  # an unknown id fails here, not in the job
    return jobs.submit("mp4", recording_id, lambda progress: store.render_mp4(recording_id, progress=progress))

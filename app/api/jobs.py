"""Long work (labelling an uploaded object's views) as jobs: started by a request, polled by the client.

The jobs of one worker run one at a time on a background thread, so a burst of uploads cannot starve
the predictions. Each job's record is also written to a folder the workers share (on every change
of state, and at most every 0.2 s of progress), so a poll that lands on another worker finds it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from app.errors import CagenetError
from app.store.files import replace_file

__all__ = ["Job", "JobRegistry", "ProgressFn"]

log = logging.getLogger("cagenet.api")
ProgressFn = Callable[[int, int], None]
JobStatus = Literal["queued", "running", "succeeded", "failed"]


@dataclass
class Job:
    id: str
    kind: str
    subject: str
    status: JobStatus = "queued"
    done: int = 0
    total: int = 0
    created_s: float = field(default_factory=time.time)
    finished_s: float | None = None
    result: dict[str, Any] | None = None
    error: str | None = None

    def document(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "subject": self.subject,
            "status": self.status,
            "progress": {"done": self.done, "total": self.total},
            "result": self.result,
            "error": self.error,
            "links": {"self": f"/v1/jobs/{self.id}"},
        }


class JobRegistry:
    def __init__(self, capacity: int = 256, folder: Path | None = None) -> None:
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._lock = threading.Lock()
        self._capacity = capacity
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cagenet-job")
        self._folder = folder
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)

    def _publish(self, job: Job) -> None:
        if self._folder is not None:
            # progress for the other workers to read; a job does not outlive a restart anyway
            replace_file(self._folder / f"{job.id}.json", json.dumps(job.document()).encode(), durable=False)

    def submit(self, kind: str, subject: str, work: Callable[[ProgressFn], dict[str, Any]]) -> Job:
        job = Job(uuid.uuid4().hex, kind, subject)
        with self._lock:
            self._jobs[job.id] = job
            finished = [k for k, j in self._jobs.items() if j.status in ("succeeded", "failed")]
            for key in finished[: max(0, len(self._jobs) - self._capacity)]:
                del self._jobs[key]

        last_write = [0.0]

        def progress(done: int, total: int) -> None:
            job.done, job.total = done, total
            if time.monotonic() - last_write[0] >= 0.2:
                last_write[0] = time.monotonic()
                self._publish(job)

        def run() -> None:
            job.status = "running"
            self._publish(job)
            try:
                job.result = work(progress)
                job.status = "succeeded"
            except CagenetError as error:
                job.error, job.status = str(error), "failed"
            except Exception as error:  # a job must end in a state the client can read
                log.exception("job %s (%s %s) failed", job.id, kind, subject)
                job.error, job.status = f"internal error: {type(error).__name__}", "failed"
            finally:
                job.finished_s = time.time()
                self._publish(job)

        self._publish(job)
        self._pool.submit(run)
        return job

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            return self._jobs.get(job_id)

    def document(self, job_id: str) -> dict[str, Any] | None:
        """The job's record from this worker, else from the shared folder."""
        job = self.get(job_id)
        if job is not None:
            return job.document()
        if self._folder is None or not (len(job_id) == 32 and all(c in "0123456789abcdef" for c in job_id)):
            return None
        try:
            doc: dict[str, Any] = json.loads((self._folder / f"{job_id}.json").read_bytes())
        except (FileNotFoundError, ValueError):
            return None
        return doc

    def active_for(self, subject: str) -> Job | None:
        with self._lock:
            for job in reversed(self._jobs.values()):
                if job.subject == subject and job.status in ("queued", "running"):
                    return job
        return None

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

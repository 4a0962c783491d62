"""Long work (labelling an uploaded object's views) as jobs: started by a request, polled by the client.

The jobs of one worker run one at a time on a background thread, so a burst of uploads cannot starve
the predictions; job records live in this worker's memory (an upload's 202 names the job's URL, and
the object itself is on disk for every worker).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

from app.errors import CagenetError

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
    def __init__(self, capacity: int = 256) -> None:
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._lock = threading.Lock()
        self._capacity = capacity
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cagenet-job")

    def submit(self, kind: str, subject: str, work: Callable[[ProgressFn], dict[str, Any]]) -> Job:
        job = Job(uuid.uuid4().hex, kind, subject)
        with self._lock:
            self._jobs[job.id] = job
            finished = [k for k, j in self._jobs.items() if j.status in ("succeeded", "failed")]
            for key in finished[: max(0, len(self._jobs) - self._capacity)]:
                del self._jobs[key]

        def progress(done: int, total: int) -> None:
            job.done, job.total = done, total

        def run() -> None:
            job.status = "running"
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

        self._pool.submit(run)
        return job

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            return self._jobs.get(job_id)

    def active_for(self, subject: str) -> Job | None:
        with self._lock:
            for job in reversed(self._jobs.values()):
                if job.subject == subject and job.status in ("queued", "running"):
                    return job
        return None

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

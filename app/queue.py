"""Enqueueing analysis jobs, by task name only (``app`` never imports ``workers``).

A job is enqueued only after its row is committed: a worker that gets the message always finds the row.
"""

from __future__ import annotations

from functools import lru_cache

from celery import Celery

ANALYZE_TASK = "vbi.analyze"
QUEUE = "vbi"


@lru_cache(maxsize=4)
def _client(broker_url: str) -> Celery:
    return Celery("vbi-api", broker=broker_url, broker_connection_retry_on_startup=True)


def enqueue_analysis(broker_url: str, job_id: str) -> None:
    """Send one ``vbi.analyze(job_id)`` message to the workers' queue."""
    _client(broker_url).send_task(ANALYZE_TASK, args=[job_id], queue=QUEUE)


def broker_reachable(broker_url: str, timeout_s: float = 2.0) -> bool:
    """Whether the broker answers (for ``/readyz``)."""
    try:
        with _client(broker_url).connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=timeout_s)
        return True
    except Exception:
        return False

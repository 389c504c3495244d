"""The Celery application of the analysis workers.

The settings are the ones that keep a long job from being lost or run twice: the message is
acknowledged only after the task returns (``acks_late``) and given back when the worker process dies
(``reject_on_worker_lost``); a worker takes one message at a time (prefetch 1); the broker redelivers
an unacknowledged message only after a visibility timeout longer than the hard time limit; each child
process is replaced when it grows past the memory limit. The database row, not the broker, is the
source of truth: a redelivered message finds its job already claimed and does nothing
(``workers.tasks``), and ``vbi.requeue_lost`` (every ``requeue_sweep_s``, from the beat) finds jobs whose
message or worker was lost; ``vbi.purge_raw`` (every ``retention_sweep_s``) deletes the raw uploads
whose retention ran out (``app.retention``).
"""

from __future__ import annotations

from celery import Celery

from app.settings import Settings, get_settings

ANALYZE_TASK = "vbi.analyze"
REQUEUE_TASK = "vbi.requeue_lost"
PURGE_TASK = "vbi.purge_raw"
QUEUE = "vbi"


def make_celery(settings: Settings | None = None) -> Celery:
    """A Celery app for ``settings`` (the broker is ``VBI_BROKER_URL``)."""
    s = settings or get_settings()
    app = Celery("vbi", broker=s.broker_url or "redis://127.0.0.1:6379/0", include=["workers.tasks"])
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_soft_time_limit=s.job_soft_time_limit_s,
        task_time_limit=s.job_hard_time_limit_s,
        broker_transport_options={"visibility_timeout": s.broker_visibility_timeout_s},
        worker_max_memory_per_child=s.worker_max_memory_mb * 1024,  # KiB
        task_default_queue=QUEUE,
        task_ignore_result=True,
        task_serializer="json",
        accept_content=["json"],
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        beat_schedule={
            # a sweep that waited behind a long job is stale: dropped unconsumed, not run late in a pile
            "requeue-lost-jobs": {
                "task": REQUEUE_TASK,
                "schedule": s.requeue_sweep_s,
                "options": {"expires": s.requeue_sweep_s},
            },
            "purge-expired-raw-uploads": {
                "task": PURGE_TASK,
                "schedule": s.retention_sweep_s,
                "options": {"expires": s.retention_sweep_s},
            },
        },
    )
    return app


celery_app = make_celery()

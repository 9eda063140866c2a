"""Several independent jobs (one traversal each) at once, in worker processes or on a Ray cluster.

    results = run_jobs(recon.reconstruct_main, configs, workers=0)   # 0: one worker per core
    results = run_jobs(recon.reconstruct_main, configs, ray="auto")  # a local Ray cluster
    results = run_jobs(recon.reconstruct_main, configs, ray="10.0.0.1:6379")  # a running one

Local workers are spawned (fresh interpreters: no inherited EGL or OpenMP state) and each gets
cores // workers threads for torch, OpenMP/BLAS and OpenCV, so that the processes do not
oversubscribe the CPU. On Ray every job is a task of one CPU (one thread), retried when its
worker or node dies; the outputs must go to a path that every node sees. A job's output depends
only on the job, and every stage writes atomically or resumes, so the files are the same
whatever the executor and the number of workers, and a retried job leaves nothing half-written.
Every line a job prints to stderr is prefixed with its label. When a job fails, the others still
finish; then the first failure is raised.
"""

import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import socket
import sys

from . import log
from .errors import ConfigError, StructVPRError

logger = logging.getLogger(__name__)

# OpenMP/BLAS, and Mesa's llvmpipe rasteriser (read when a renderer's EGL context is created)
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")
RAY_RETRIES = 3  # a job whose worker died is run again this many times
RAY_OBJECT_STORE = 200 * 2**20  # a local cluster's object store: jobs pass configs, not arrays


def cores():
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_jobs(fn, jobs, workers=0, labels=None, ray=None, shared=None):
    """[fn(job) for job in jobs], run by `workers` processes (0: cores(); 1 or a single job: in
    this process), or with `ray` (a cluster address, or "auto": a local cluster of `workers`
    CPUs) as Ray tasks. `fn` must be importable by name (a module-level function). With
    `shared` (an object every job reads, e.g. a fitted model): [fn(shared, job) ...], the object
    sent once to each worker process, or put once in Ray's object store, not once per job."""
    jobs = list(jobs)
    labels = list(labels) if labels is not None else [str(i) for i in range(len(jobs))]
    extra = () if shared is None else (shared,)
    if ray:
        outcomes = _run_ray(fn, jobs, labels, ray, workers, extra)
    else:
        outcomes = _run_local(fn, jobs, labels, workers, extra)
    errors = [(k, e) for k, (ok, e) in enumerate(outcomes) if not ok]
    if errors:
        raise errors[0][1]
    return [r for _, r in outcomes]


def _done(labels, k, count, n, error=None):
    logger.info(
        f"[{labels[k]}] "
        + (f"failed: {error}" if error is not None else "done")
        + f" ({count}/{n} jobs)"
    )


def _run_local(fn, jobs, labels, workers, extra=()):
    """[(True, result) or (False, exception)] per job, in worker processes."""
    workers = min(workers or cores(), len(jobs))
    if workers <= 1:
        return [(True, fn(*extra, job)) for job in jobs]
    threads = max(1, cores() // workers)
    logger.info(f"{len(jobs)} jobs in {workers} worker processes, {threads} thread(s) each")
    outcomes = [None] * len(jobs)
    with (
        _thread_env(threads),
        concurrent.futures.ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(threads, extra),
        ) as pool,
    ):
        futures = {
            pool.submit(_local_job, fn, job, label): k
            for k, (job, label) in enumerate(zip(jobs, labels))
        }
        for count, done in enumerate(concurrent.futures.as_completed(futures), 1):
            k = futures[done]
            try:
                outcomes[k] = (True, done.result())
                _done(labels, k, count, len(jobs))
            except Exception as e:  # the others go on; reported by run_jobs
                outcomes[k] = (False, e)
                _done(labels, k, count, len(jobs), e)
    return outcomes


def _run_ray(fn, jobs, labels, address, workers, extra=()):
    """[(True, result) or (False, exception)] per job, as Ray tasks."""
    os.environ.setdefault(
        "RAY_DEDUP_LOGS", "0"
    )  # progress lines differ only in numbers: keep them all
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--ray needs Ray, an optional extra: pip install 'structvpr[distributed]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        try:
            if address == "auto":  # Ray's own "local": a new cluster even if one runs here
                ray.init(
                    address="local",
                    num_cpus=workers or cores(),
                    include_dashboard=False,
                    object_store_memory=RAY_OBJECT_STORE,
                    logging_level="warning",
                )
            else:
                if not _reachable(
                    address
                ):  # Ray itself would retry an unreachable head for minutes
                    raise ConnectionError("nothing answers there")
                ray.init(address=address, logging_level="warning")
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise ConfigError(
                f"--ray {address}: cannot reach a Ray cluster ({e}); give the head's "
                f"HOST:PORT (`ray start --head` prints it) or auto for a local cluster"
            ) from None
    try:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        logger.info(
            f"{len(jobs)} jobs on the Ray cluster at {address} ({cpus} CPUs, one thread per job)"
        )
        task = ray.remote(_ray_job).options(
            num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False
        )
        extra = tuple(
            ray.put(x) for x in extra
        )  # once; a task's ObjectRef argument arrives as the object
        refs = {
            task.remote(fn, job, label, os.getcwd(), *extra): k
            for k, (job, label) in enumerate(zip(jobs, labels))
        }
        outcomes, pending = [None] * len(jobs), list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            k = refs[ready[0]]
            try:
                outcomes[k] = (True, ray.get(ready[0]))
                _done(labels, k, len(jobs) - len(pending), len(jobs))
            except ray.exceptions.RayTaskError as e:  # the job raised: its own error
                cause = e.cause if isinstance(e.cause, Exception) else StructVPRError(str(e))
                outcomes[k] = (False, cause)
                _done(labels, k, len(jobs) - len(pending), len(jobs), cause)
            except ray.exceptions.RayError as e:  # its worker or node died every time
                err = StructVPRError(f"[{labels[k]}] lost after {RAY_RETRIES} retries: {e}")
                outcomes[k] = (False, err)
                _done(labels, k, len(jobs) - len(pending), len(jobs), err)
        return outcomes
    finally:
        if started:
            ray.shutdown()


def _reachable(address, timeout=5.0):
    """Whether HOST:PORT (or ray://HOST:PORT) accepts a connection."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def _ray_job(fn, job, label, cwd, *extra):
    """One job in a Ray worker: relative paths as on the driver (the shared file system is
    mounted at the same place on every node), one thread (the task holds one CPU)."""
    if os.path.isdir(cwd):
        os.chdir(cwd)
    os.environ["LP_NUM_THREADS"] = "1"  # Ray sets OMP_NUM_THREADS from the task's CPUs, not this
    _limit_threads(1)
    return _labelled(fn, job, label, extra)


_worker_extra = ()  # in a local worker process: run_jobs' (shared,) or ()


def _init_worker(threads, extra):
    global _worker_extra
    _worker_extra = extra
    _limit_threads(threads)


def _local_job(fn, job, label):
    return _labelled(fn, job, label, _worker_extra)


@contextlib.contextmanager
def _thread_env(threads):
    """Thread counts in the environment the workers are spawned with (read by OpenMP and BLAS
    when they load, before any initializer could run)."""
    old = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update({v: str(threads) for v in _THREAD_VARS})
    try:
        yield
    finally:
        for v, value in old.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


def _limit_threads(threads):
    import cv2
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)


class _Prefixed:
    """A text stream that starts every line with a label."""

    def __init__(self, stream, label):
        self.stream, self.prefix, self.at_start = stream, f"[{label}] ", True

    def write(self, text):
        for part in text.splitlines(keepends=True):
            if self.at_start:
                self.stream.write(self.prefix)
            self.stream.write(part)
            self.at_start = part.endswith("\n")
        return len(text)

    def flush(self):
        self.stream.flush()


def _labelled(fn, job, label, extra=()):
    from .errors import one_line_warnings

    stderr = sys.stderr
    sys.stderr = _Prefixed(stderr, label)
    log.in_worker()
    try:
        with one_line_warnings():
            return fn(*extra, job)
    finally:
        sys.stderr.flush()
        sys.stderr = stderr

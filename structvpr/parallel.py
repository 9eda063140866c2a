"""Several independent jobs (one traversal each) at once, in worker processes.

    results = run_jobs(recon.reconstruct_main, configs, workers=0)   # 0: one worker per core

Workers are spawned (fresh interpreters: no inherited EGL or OpenMP state) and each gets
cores // workers threads for torch, OpenMP/BLAS and OpenCV, so that the processes do not
oversubscribe the CPU. A job's output depends only on the job, so the files are the same
whatever the number of workers. Every line a job prints to stderr is prefixed with its label.
When a job fails, the others still finish; then the first failure is raised.
"""
import concurrent.futures
import contextlib
import multiprocessing
import os
import sys

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def cores():
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not Linux
        return os.cpu_count() or 1


def run_jobs(fn, jobs, workers=0, labels=None, log=None):
    """[fn(job) for job in jobs], run by `workers` processes (0: cores(); 1 or a single job: in
    this process). `fn` must be importable by name (a module-level function)."""
    jobs = list(jobs)
    labels = list(labels) if labels is not None else [str(i) for i in range(len(jobs))]
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    workers = min(workers or cores(), len(jobs))
    if workers <= 1:
        return [fn(job) for job in jobs]
    threads = max(1, cores() // workers)
    log(f"{len(jobs)} jobs in {workers} worker processes, {threads} thread(s) each")
    results, errors = [None] * len(jobs), []
    with _thread_env(threads), concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_limit_threads, initargs=(threads,)) as pool:
        futures = {pool.submit(_labelled, fn, job, label): k for k, (job, label) in enumerate(zip(jobs, labels))}
        for done in concurrent.futures.as_completed(futures):
            k = futures[done]
            try:
                results[k] = done.result()
                log(f"[{labels[k]}] done")
            except Exception as e:            # the others go on; reported below
                errors.append((k, e))
                log(f"[{labels[k]}] failed: {e}")
    if errors:
        raise min(errors, key=lambda x: x[0])[1]
    return results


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


def _labelled(fn, job, label):
    from .errors import one_line_warnings
    stderr = sys.stderr
    sys.stderr = _Prefixed(stderr, label)
    try:
        with one_line_warnings():
            return fn(job)
    finally:
        sys.stderr.flush()
        sys.stderr = stderr

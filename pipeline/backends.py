"""Where batch work runs: a local process pool (default) or Ray tasks on a cluster.

One mechanism for every batch command: ``run_ordered(fn, jobs, ...)`` calls ``fn`` on each
job somewhere and yields the results **in job order**, so what the driver writes from them
(manifests, summaries) is the same whatever the backend or worker count.

Outputs. With ``out`` given, ``fn`` is called as ``fn(job, out=out_dir)`` and may write files
under ``out_dir``:

- local: ``out_dir`` is ``out`` itself (workers share the driver's filesystem);
- ray: ``out_dir`` is a fresh scratch directory on whichever node runs the task; the task
  returns the files' bytes with its result and the **driver** writes them under ``out``
  (atomically, same relative paths) before yielding the result. So a multi-node cluster
  needs no shared filesystem and a lost worker loses no shard: its task is rerun.

Without ``out``, ``fn(job)`` is called and any side effects must land on a filesystem the
driver can read (true for a local Ray cluster; on a real cluster, a shared mount).

Worker loss. A worker process that dies (segfault, OOM kill, node lost) reruns its job, at
most ``max_retries`` times: Ray's task retries on the ray backend, a rebuilt pool on the
local one. Exceptions raised by ``fn`` itself are not retried; they reach the caller as
the original exception (a ``PipelineError`` stays one).

Ray is optional (``pip install 'sumodrive[ray]'``). ``fn`` and jobs must be picklable
(module-level functions, ``functools.partial``, frozen dataclasses), and on a remote
cluster every node needs sumodrive installed (same version) and the towns available.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import logging
import multiprocessing
import multiprocessing.context as mpc
import os
import shutil
import signal
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

from pipeline.errors import PipelineError

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
RAY_INSTALL_HINT = "--backend ray needs Ray: pip install 'sumodrive[ray]' (or 'ray>=2.9')"
# Environment the workers must see like the driver: user/town dirs, one BLAS thread per
# worker (workers are the parallelism; more threads only oversubscribe the cores).
FORWARDED_ENV = ("SUMODRIVE_HOME", "SUMODRIVE_CACHE")
WORKER_THREADS_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                      "OPENBLAS_NUM_THREADS": "1"}
# Finished ray results held for their turn, per worker: bounds the driver's memory when
# one slow job holds up the ordered output.
MAX_AHEAD = 4
CONNECT_TIMEOUT_S = 5.0  # to a cluster's head (GCS) before handing over to ray.init
_WORKER_DIED = object()  # sentinel: Ray retried a task max_retries times, its worker died

J = TypeVar("J")
R = TypeVar("R")


class BackendError(PipelineError):
    """A backend that cannot be used (Ray missing, cluster unreachable) or a job whose
    worker kept dying past ``max_retries``."""


@dataclass(frozen=True, slots=True)
class Shipped:
    """A ray task's answer: ``fn``'s result plus the files it wrote, as
    ``(relative posix path, bytes)`` pairs in sorted path order."""

    result: Any
    files: tuple[tuple[str, bytes], ...]


def run_ordered(
    fn: Callable[..., R], jobs: Sequence[J], *, workers: int, backend: str = "local",
    address: str | None = None, max_retries: int = 2, out: Path | None = None,
    lost: Callable[[J], R] | None = None, isolate: bool = False,
) -> Iterator[R]:
    """Yield ``fn(job)`` (or ``fn(job, out=out_dir)``) for every job, in job order, running
    up to ``workers`` jobs at once on ``backend`` ("local" or "ray"; ``address`` = a Ray
    cluster, None = a local one of ``workers`` CPUs). A job whose worker keeps dying yields
    ``lost(job)`` (computed here, in the driver), or raises BackendError when ``lost`` is
    None. ``isolate`` runs jobs in worker processes even with one worker (a crash or the
    simulator's one-per-process limit never touches the caller). Stopping the iteration
    early cancels the jobs not started."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if workers < 1 or max_retries < 0:
        raise ValueError("workers must be >= 1 and max_retries >= 0")
    if backend == "ray":
        return _run_ray(fn, jobs, workers, address, max_retries, out, lost)
    if address is not None:
        raise BackendError("--address is for --backend ray")
    if workers == 1 and not isolate:
        return _run_inline(fn, jobs, out)
    return _run_pool(fn, jobs, workers, max_retries, out, lost)


def _call(fn: Callable[..., R], job: Any, out: Path | None) -> R:
    with one_thread_per_job():
        return fn(job) if out is None else fn(job, out=out)


@contextmanager
def one_thread_per_job() -> Iterator[None]:
    """OpenCV's thread pool off while a job runs, and the caller's setting back afterwards.
    Batch work is parallel over processes, one job per core, so cv2's extra threads only
    add hand-offs between them: with one thread a 4-route Town05 collection spends half
    the system time (0.5 -> 0.25 s) and runs a few per cent faster per core; the images
    are the same."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def _run_inline(fn: Callable[..., R], jobs: Sequence[J], out: Path | None) -> Iterator[R]:
    """One worker: the jobs run in this process, one after the other."""
    for job in jobs:
        yield _call(fn, job, out)


_SPAWN = multiprocessing.get_context("spawn")
ROUTE_PRELOAD = ["pipeline.evaluation.preload"]  # what a route process imports and warms
ROUTE_TOWNS_ENV = "SUMODRIVE_ROUTE_TOWNS"  # towns the fork server loads (comma-separated)


def route_context() -> mpc.SpawnContext | mpc.ForkServerContext:
    """Where the lockstep group's route processes come from: forked from a fork server
    that imported what a route needs and loaded the towns named in ROUTE_TOWNS_ENV once
    (ROUTE_PRELOAD), so each starts warm (about 2.6 s of CPU less a process for Town05);
    spawned where the platform has no fork server. The server is started by the first
    route process and ends with the process that started it."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return _SPAWN
    context = multiprocessing.get_context("forkserver")
    assert isinstance(context, mpc.ForkServerContext)
    context.set_forkserver_preload(ROUTE_PRELOAD)
    return context


PARENT_POLL_S = 0.5  # how often a pool worker checks that the process that made it lives
PR_SET_PDEATHSIG = 1  # linux/prctl.h
PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h


@functools.cache
def _libc() -> Any:
    """The C library, or None where it cannot be loaded (found once: find_library runs a
    subprocess)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


def prctl(option: int, value: Any) -> int:
    """Linux's prctl(2) with one argument (a number or a ctypes pointer); -1 where the C
    library has no prctl."""
    try:
        return int(_libc().prctl(option, value, 0, 0, 0))
    except AttributeError:
        return -1


def _process_table() -> dict[int, tuple[int, str]]:
    """Every process's parent id and state letter (Z: ended, not yet waited for), from
    /proc (Linux; empty elsewhere)."""
    table: dict[int, tuple[int, str]] = {}
    if not os.path.isdir("/proc"):
        return table
    for name in os.listdir("/proc"):
        if name.isdigit() and (fields := proc_stat_fields(int(name))) is not None:
            table[int(name)] = (int(fields[1]), fields[0].decode())
    return table


def proc_stat_fields(pid: int) -> list[bytes] | None:
    """The fields of /proc/PID/stat after the command name (state, ppid, ...: field 3 of
    proc(5) first); None once the process is gone (Linux)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            return stat.read().rsplit(b")", 1)[1].split()
    except OSError:
        return None


def child_processes(parent: int) -> dict[int, str]:
    """Children of process ``parent``, live and ended (not yet waited for), with their
    state letter (Z: ended), from /proc (Linux; empty elsewhere)."""
    return {pid: state for pid, (ppid, state) in _process_table().items() if ppid == parent}


def descendant_processes(root: int) -> dict[int, str]:
    """Every process below ``root`` (children, theirs, ...), with its state letter."""
    table = _process_table()
    below: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        below.setdefault(ppid, []).append(pid)
    found: dict[int, str] = {}
    todo = list(below.get(root, ()))
    while todo:
        pid = todo.pop()
        if pid not in found:
            found[pid] = table[pid][1]
            todo.extend(below.get(pid, ()))
    return found


PR_GET_CHILD_SUBREAPER = 37  # linux/prctl.h
LEFT_PROCESS_GRACE_S = 2.0  # a process a route left behind has this long to end on SIGTERM


@contextmanager
def ending_what_it_starts() -> Iterator[None]:
    """Processes started below this one while the block runs end with it: those still
    alive get SIGTERM, and SIGKILL LEFT_PROCESS_GRACE_S later (a user's agent's helper
    process, a server it launched). Left running, they kept the evaluation's output pipe
    open (``evaluate ... | tail`` never returned) and took CPU from the next routes. While
    the block runs this process adopts its orphaned descendants (PR_SET_CHILD_SUBREAPER),
    so a double-forked daemon is found too. Linux only (elsewhere nothing is ended)."""
    me = os.getpid()
    before = set(descendant_processes(me))
    was_reaper = _is_subreaper()
    prctl(PR_SET_CHILD_SUBREAPER, 1)
    try:
        yield
    finally:
        try:
            _end_processes(me, before)
        finally:
            prctl(PR_SET_CHILD_SUBREAPER, int(was_reaper))


def _is_subreaper() -> bool:
    import ctypes

    flag = ctypes.c_int(0)
    return prctl(PR_GET_CHILD_SUBREAPER, ctypes.byref(flag)) == 0 and bool(flag.value)


def _end_processes(me: int, before: set[int]) -> None:
    """End (and wait for) the descendants of ``me`` that are not in ``before``."""
    sig, deadline = signal.SIGTERM, time.monotonic() + LEFT_PROCESS_GRACE_S
    signalled: set[int] = set()
    while True:
        left = {p: s for p, s in descendant_processes(me).items() if p not in before}
        live = [p for p, s in left.items() if s != "Z"]
        if live and not signalled:
            log.warning("%d process(es) started by the route's work outlived it: ending them "
                        "(pids %s)", len(live), ", ".join(map(str, sorted(live))))
        for pid in left:
            if left[pid] == "Z":
                with contextlib.suppress(ChildProcessError):  # ours to wait for, or not
                    os.waitpid(pid, os.WNOHANG)
            elif pid not in signalled or sig == signal.SIGKILL:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, sig)
                signalled.add(pid)
        if not left:
            return
        if time.monotonic() > deadline:
            if sig == signal.SIGKILL:
                log.warning("process(es) %s would not end", ", ".join(map(str, sorted(left))))
                return
            sig, deadline = signal.SIGKILL, time.monotonic() + LEFT_PROCESS_GRACE_S
        time.sleep(0.02)


def _init_pool_worker(parent: int) -> None:
    """Set up a pool worker made by process ``parent`` (passed in: if the parent died while
    this worker was still starting, the worker's parent id is already another one)."""
    for key, value in WORKER_THREADS_ENV.items():
        os.environ.setdefault(key, value)
    _die_with_parent(parent)


def _die_with_parent(parent: int) -> None:
    """End this worker once its parent is gone (killed with -9 or -TERM, it cannot stop its
    pool; orphaned workers drove the queued routes on, wrote into the output folder and then
    idled for good). On Linux the kernel sends SIGKILL at once (PR_SET_PDEATHSIG: the pool
    spawns its workers from the thread that submits, which lives as long as the run); a
    daemon thread that sees the parent id change covers other systems and a parent that
    died before this ran, within PARENT_POLL_S of a moment the worker holds no C call."""
    import threading

    prctl(PR_SET_PDEATHSIG, signal.SIGKILL)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _run_pool(fn: Callable[..., R], jobs: Sequence[J], workers: int, max_retries: int,
              out: Path | None, lost: Callable[[J], R] | None) -> Iterator[R]:
    """A spawn-context process pool (one simulation per process). A dead worker breaks the
    whole pool without saying whose job killed it: the job next in turn is then run alone
    (which shows whether it is the culprit), results already finished are kept, and a new
    pool takes the rest."""
    results: dict[int, R] = {}  # finished out of turn; kept across pool rebuilds
    i = 0
    while i < len(jobs):
        broken = False
        with _pool(min(workers, len(jobs) - i)) as pool:
            futures = {j: pool.submit(_call, fn, jobs[j], out)
                       for j in range(i, len(jobs)) if j not in results}
            try:
                while i < len(jobs):
                    if i not in results:
                        try:
                            results[i] = futures[i].result()
                        except cf.process.BrokenProcessPool:
                            broken = True
                            break
                    yield results.pop(i)
                    i += 1
            finally:
                _keep_finished(futures, results)
                for future in futures.values():
                    future.cancel()
        if broken:
            log.warning("job %d: a worker died; running it alone", i)
            results[i] = _run_alone(fn, jobs[i], i, max_retries, out, lost)


_shared_pool: cf.ProcessPoolExecutor | None = None  # kept open by cluster("local", ...)
_shared_workers = 0


@contextmanager
def _pool(workers: int) -> Iterator[cf.ProcessPoolExecutor]:
    """The pool ``cluster("local")`` keeps open (its workers keep their warm caches: imports,
    town geometry, sensor scenes), or a fresh one for this call. A shared pool that breaks
    is dropped, so the next call starts a new one."""
    global _shared_pool
    if _shared_pool is not None and workers <= _shared_workers:
        try:
            yield _shared_pool
        except cf.process.BrokenProcessPool:
            _shared_pool.shutdown(wait=False, cancel_futures=True)
            _shared_pool = None
            raise
        if getattr(_shared_pool, "_broken", False):
            _shared_pool.shutdown(wait=False, cancel_futures=True)
            _shared_pool = None
        return
    with cf.ProcessPoolExecutor(workers, mp_context=_SPAWN,
                                initializer=_init_pool_worker, initargs=(os.getpid(),)) as pool:
        yield pool


def _keep_finished(futures: dict[int, cf.Future], results: dict[int, Any]) -> None:
    for j, future in futures.items():
        if j not in results and future.done() and not future.cancelled():
            if future.exception() is None:
                results[j] = future.result()


def _run_alone(fn: Callable[..., R], job: J, index: int, max_retries: int, out: Path | None,
               lost: Callable[[J], R] | None) -> R:
    """Run one job in its own worker process, up to ``max(1, max_retries)`` times (the
    pool's attempt was the first); ``lost(job)`` or BackendError once it always dies."""
    attempts = max(1, max_retries)
    for _ in range(attempts):
        with cf.ProcessPoolExecutor(1, mp_context=_SPAWN, initializer=_init_pool_worker,
                                    initargs=(os.getpid(),)) as pool:
            try:
                return pool.submit(_call, fn, job, out).result()
            except cf.process.BrokenProcessPool:
                continue
    return _give_up(job, index, f"its worker died {attempts + 1} times", max_retries, lost)


def _give_up(job: J, index: int, why: str, max_retries: int,
             lost: Callable[[J], R] | None) -> R:
    if lost is None:
        raise BackendError(f"job {index}: {why} (max_retries={max_retries})")
    log.error("job %d: %s; recorded as lost", index, why)
    return lost(job)


def ship_outputs(fn: Callable[..., Any], job: Any) -> Shipped:
    """Run ``fn(job, out=scratch)`` in a fresh scratch directory and return its result with the
    bytes of every file it wrote there. Runs inside a Ray worker."""
    scratch = Path(tempfile.mkdtemp(prefix="sumodrive-task-"))
    try:
        result = fn(job, out=scratch)
        files = tuple(
            (path.relative_to(scratch).as_posix(), path.read_bytes())
            for path in sorted(scratch.rglob("*")) if path.is_file()
        )
        return Shipped(result, files)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _write_all(data: bytes, handle: IO[bytes]) -> None:
    handle.write(data)


def write_shipped(out: Path, files: Sequence[tuple[str, bytes]]) -> None:
    """Write a task's files under ``out`` (driver side), each atomically (tmp + rename)."""
    from networks.files import atomic_write_bytes

    root = out.resolve()
    for relative, data in files:
        path = (root / relative).resolve()
        if root not in path.parents:
            raise BackendError(f"a task wrote outside its output directory: {relative}")
        atomic_write_bytes(path, functools.partial(_write_all, data))


def require_ray() -> None:
    """Raise the one-line install hint unless Ray is importable (cheap: imports nothing)."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise BackendError(RAY_INSTALL_HINT)


def import_ray() -> Any:
    """The ``ray`` module, or a one-line BackendError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise BackendError(RAY_INSTALL_HINT) from None
    return ray


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Fail fast (one line) on a ``host:port`` nobody listens on; Ray itself retries for
    minutes. Other address forms ("auto", "ray://...") are left to Ray."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "/" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise BackendError(f"cannot reach a Ray cluster at {address}: {exc.strerror or exc}"
                           ) from None


def _ray_connect(ray: Any, address: str | None, workers: int) -> bool:
    """Connect to ``address`` or start a local cluster of ``workers`` CPUs on 127.0.0.1;
    True when this call started it (and so must shut it down)."""
    if ray.is_initialized():
        return False
    env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ} | WORKER_THREADS_ENV
    common = {"runtime_env": {"env_vars": env}, "log_to_driver": False,
              "logging_level": logging.WARNING, "configure_logging": False}
    try:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1",
                     **common)
        else:
            check_reachable(address)
            ray.init(address=address, **common)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = address or "a local cluster"
        raise BackendError(f"cannot start Ray on {where}: {str(exc).splitlines()[0]}") from None
    return True


@contextmanager
def cluster(backend: str, address: str | None = None, workers: int = 1) -> Iterator[None]:
    """Keep one Ray connection (or local cluster of ``workers`` CPUs) open for several
    ``run_ordered`` calls, e.g. a study's collect + evaluate steps, instead of starting one
    per call (~10 s each). For the local backend, one process pool of ``workers`` stays
    open instead, so workers keep their warm caches from call to call (one worker too: the
    calls that isolate their jobs, as evaluations do, use it; its processes start only when
    a job needs one)."""
    global _shared_pool, _shared_workers
    if backend != "ray":
        if _shared_pool is not None or workers < 1:
            yield
            return
        _shared_pool = cf.ProcessPoolExecutor(workers, mp_context=_SPAWN,
                                              initializer=_init_pool_worker,
                                              initargs=(os.getpid(),))
        _shared_workers = workers
        try:
            yield
        finally:
            if _shared_pool is not None:
                _shared_pool.shutdown(cancel_futures=True)
            _shared_pool, _shared_workers = None, 0
        return
    ray = import_ray()
    started = _ray_connect(ray, address, workers)
    try:
        yield
    finally:
        if started:
            ray.shutdown()


def _run_ray(fn: Callable[..., R], jobs: Sequence[J], workers: int, address: str | None,
             max_retries: int, out: Path | None, lost: Callable[[J], R] | None) -> Iterator[R]:
    ray = import_ray()  # fail here, at the call, not at the first next()
    return _ray_results(ray, fn, jobs, workers, address, max_retries, out, lost)


def _ray_results(ray: Any, fn: Callable[..., R], jobs: Sequence[J], workers: int,
                 address: str | None, max_retries: int, out: Path | None,
                 lost: Callable[[J], R] | None) -> Iterator[R]:
    """Keep ``workers`` tasks running; finished ones wait in job order for their turn."""
    started = _ray_connect(ray, address, workers)
    task = ray.remote(_ray_task).options(num_cpus=1, max_retries=max_retries,
                                         retry_exceptions=False)
    refs: dict[int, Any] = {}
    submitted = 0
    try:
        for i in range(len(jobs)):
            while True:
                running = _unfinished(ray, list(refs.values()))
                while (submitted < len(jobs) and len(running) < workers
                       and len(refs) < MAX_AHEAD * workers):
                    refs[submitted] = task.remote(fn, jobs[submitted], out is not None)
                    running.append(refs[submitted])
                    submitted += 1
                if ray.wait([refs[i]], timeout=0)[0]:
                    break
                ray.wait(running, num_returns=1)
            answer = _ray_get(ray, refs.pop(i))
            if answer is _WORKER_DIED:
                why = f"its worker died {max_retries + 1} times"
                yield _give_up(jobs[i], i, why, max_retries, lost)
                continue
            if out is not None:
                write_shipped(out, answer.files)
                answer = answer.result
            yield answer
    finally:
        for ref in refs.values():
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _unfinished(ray: Any, refs: list[Any]) -> list[Any]:
    return ray.wait(refs, num_returns=len(refs), timeout=0)[1] if refs else []


def _ray_task(fn: Callable[..., Any], job: Any, ship: bool) -> Any:
    with one_thread_per_job():
        return ship_outputs(fn, job) if ship else fn(job)


def _ray_get(ray: Any, ref: Any) -> Any:
    """The task's value (``_WORKER_DIED`` when Ray gave up on it); ``fn``'s own exception
    re-raised as itself."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause
        if isinstance(cause, BaseException):
            raise cause from None
        raise
    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
            ray.exceptions.ObjectLostError):
        return _WORKER_DIED

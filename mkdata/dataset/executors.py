"""Executors of a build: worker processes on this machine (:func:`run_local`) or Ray core tasks
(:func:`run_ray`). Each yields the rows of its tasks as they finish."""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path

from mkdata.dataset.journal import now_utc, write_journal_row
from mkdata.dataset.worker import _worker_setup, build_sample, sample_row_base, worker_init
from mkdata.errors import ConfigError

#: a sample whose worker died this many times (killed, out of memory) is marked failed
MAX_WORKER_DEATHS = 3


def died_row(task: dict, deaths: int) -> dict:
    row = sample_row_base(task["sample"], task)
    row.update(
        status="failed",
        failure="environment",
        built_at=now_utc(),
        error=f"the worker building it died {deaths} times (killed, or out of memory)",
    )
    write_journal_row(Path(task["dataset"]), row)
    return row


def _has_main_guard(source: str) -> bool:
    """Whether Python ``source`` has a module-level ``if __name__ == "__main__":``."""
    import ast

    for node in ast.parse(source).body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare):
            parts = [node.test.left, *node.test.comparators]
            names = {p.id for p in parts if isinstance(p, ast.Name)}
            values = {p.value for p in parts if isinstance(p, ast.Constant)}
            if "__name__" in names and "__main__" in values:
                return True
    return False


def check_main_guard() -> None:
    """Refuse, before any work, to start worker processes from a script without a guard.

    The local executor starts its workers with ``spawn``, which runs the program's main script
    again in every worker (as ``__mp_main__``; Python skips packages' ``__main__`` modules, so
    ``python -m mkdata`` and the ``mkdata`` command are not concerned). A script that calls
    :func:`~mkdata.dataset.build.build_dataset` outside ``if __name__ == "__main__":`` would start
    a build in each worker: each dies at once on the dataset's lock, and every sample ended as
    failed after three worker deaths, with an out-of-memory reason that was not the cause.

    Raises:
        ConfigError: naming the script; also when called inside a worker that is re-running it.
    """
    import multiprocessing as mp
    import sys

    reason = (
        "a script that builds with worker processes must call build_dataset under "
        "'if __name__ == \"__main__\":' (each worker runs the script again), or pass workers=0"
    )
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if getattr(mp.current_process(), "_inheriting", False):  # a spawned worker running the script
        raise ConfigError(reason, path)
    name = getattr(getattr(main, "__spec__", None), "name", None)
    if not path or (name is not None and (name == "__main__" or name.endswith(".__main__"))):
        return  # interactive, a notebook, or a package's __main__: not run again by spawn
    try:
        guarded = _has_main_guard(Path(path).read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError, ValueError):
        return  # not a readable Python source (frozen, zipped): nothing to check
    if not guarded:
        raise ConfigError(reason, path)


def run_local(
    tasks: list[dict],
    workers: int,
    function: Callable[[dict], dict] | None = None,
    max_deaths: int = MAX_WORKER_DEATHS,
    threads: int | None = None,
) -> Iterator[dict]:
    """Rows of ``tasks`` run through ``function`` (default :func:`build_sample`) in ``workers``
    processes (0: in this process), as they finish; each worker computes with ``threads`` torch
    threads (None: its share of the machine, :func:`mkdata.runtime.share_cpus`).

    A worker that dies (``kill -9``, the kernel's OOM killer) breaks the process pool: the pool is
    started again and the samples that were running are submitted again; one that was running at
    ``max_deaths`` deaths is returned as a failed row. At most ``workers`` samples run at a time,
    so a death is charged only to the samples that were running.
    """
    function = function or build_sample
    if workers <= 0:
        for task in tasks:
            yield function(task)
        return
    import multiprocessing as mp
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = deque(tasks)
    deaths: dict[int, int] = {}
    while queue:
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context("spawn"),
            initializer=worker_init,
            initargs=(threads, os.getpid()),
        )
        running: dict = {}
        try:
            broken = False
            while (queue or running) and not broken:
                while queue and len(running) < workers:
                    try:
                        future = pool.submit(function, queue[0])
                    except BrokenProcessPool:  # a worker died since the last result
                        broken = True
                        break
                    running[future] = queue.popleft()
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    task = running.pop(future)
                    try:
                        row = future.result()
                    except BrokenProcessPool:
                        broken = True
                        running[future] = task  # charged below with the others that were running
                        continue
                    yield row
            lost = list(running.values())
            running.clear()
            for task in reversed(lost):
                key = id(task)
                deaths[key] = deaths.get(key, 0) + 1
                if deaths[key] >= max_deaths:
                    yield died_row(task, deaths[key])
                else:
                    queue.appendleft(task)
        except BaseException:  # Ctrl-C, or the build closing this generator
            for future in running:
                future.cancel()
            _stop_workers(pool)
            raise
        finally:
            pool.shutdown(wait=False, cancel_futures=True)


def _stop_workers(pool, timeout_s: float = 10.0) -> None:
    """Stop the processes of a ``ProcessPoolExecutor`` now and wait for them to end, so that
    none is still writing a sample after the build's last commit (a sample's files and its
    journal row are each written atomically: a worker stopped between them leaves a version that
    no row names, which the build's garbage collection removes). ``shutdown`` alone lets a
    running sample finish. The processes are the pool's private ``_processes`` (Python 3.14
    adds ``terminate_workers`` for this); a pool without them is left to ``shutdown``."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout_s)


def _ray_call(function, task: dict, setup, threads: int | None) -> dict:
    _worker_setup(threads)
    return function({**task, "setup": setup})


def check_ray_address(address: str | None, timeout_s: float = 5.0) -> None:
    """Refuse at once, in one line, a Ray address nothing answers at: ``auto`` where no Ray runs
    on this machine and ``RAY_ADDRESS`` names none, or a ``HOST:PORT`` (``ray://HOST:PORT``) that
    takes no connection within ``timeout_s`` (``ray.init`` would wait for it without end).

    Raises:
        ConfigError: naming the address and the reason.
    """
    if not address or address == "local":
        return
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:  # no ray (run_ray says so), or another layout of its internals
        return
    target = address.removeprefix("ray://")
    if not address.startswith("ray://"):
        try:
            target = canonicalize_bootstrap_address(address)
        except (ConnectionError, ValueError) as exc:
            if address == "auto" and isinstance(exc, ConnectionError):
                # Ray's own words name its CLI's --address flag
                raise ConfigError(
                    "--ray-address auto: no Ray cluster runs on this machine and RAY_ADDRESS "
                    "names none (start one with `ray start --head`, or give HOST:PORT)"
                ) from None
            raise ConfigError(f"--ray-address {address}: {str(exc).splitlines()[0]}") from None
    host, _, port = (target or "").rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray-address {address}: not HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(
            f"--ray-address {address}: no Ray cluster answers at {host}:{port} ({reason})"
        ) from None


def run_ray(
    tasks: list[dict],
    workers: int,
    address: str | None,
    gpus_per_task: float = 0.0,
    function: Callable[[dict], dict] | None = None,
    threads: int | None = None,
) -> Iterator[dict]:
    """Rows of ``tasks`` run through ``function`` (default :func:`build_sample`) as Ray core tasks
    (a local Ray instance of its own when ``address`` is None, whatever ``RAY_ADDRESS`` says or
    runs here; ``auto``: the cluster this machine is part of). Each task declares ``threads``
    CPUs (default 1) and computes with as many torch threads (None: its share of its node); the
    tasks' face setup goes into the object store once, not into every task."""
    function = function or build_sample
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(
            "--executor ray needs the 'ray' package (pip install 'mkdata[ray]')"
        ) from exc
    started = False
    if not ray.is_initialized():
        options = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address:
            try:
                ray.init(address=address, **options)
            except ConnectionError as exc:
                first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ConfigError(f"--ray-address {address}: {first}") from None
        else:
            # "local": a new instance of our own, even where RAY_ADDRESS is set or another Ray
            # runs on this machine (ray.init would join it, and refuse the CPU count)
            ray.init(
                address="local",
                num_cpus=max(1, workers) * (threads or 1),
                object_store_memory=256 * 1024 * 1024,
                **options,
            )
        started = True
    try:
        # a task whose node or worker died is run again elsewhere (its sample is published under a
        # new version; the old one, if any, is collected once the catalog no longer names it)
        remote = ray.remote(num_cpus=threads or 1, num_gpus=gpus_per_task, max_retries=3)(_ray_call)
        setups: dict = {}  # id(setup) -> ObjectRef
        pending = []
        for task in tasks:
            setup = task.get("setup")
            if id(setup) not in setups:
                setups[id(setup)] = ray.put(setup)
            rest = {k: v for k, v in task.items() if k != "setup"}
            pending.append(remote.remote(function, rest, setups[id(setup)], threads))
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def execute(
    tasks: list[dict],
    executor: str,
    workers: int,
    ray_address: str | None,
    gpus_per_task: float,
    function: Callable[[dict], dict] | None = None,
    threads: int | None = None,
) -> Iterator[dict]:
    if executor == "ray":
        return run_ray(
            tasks, workers, ray_address, gpus_per_task, function=function, threads=threads
        )
    return run_local(tasks, workers, function=function, threads=threads)

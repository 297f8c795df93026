"""The ensemble on Dask (``--scheduler tcp://HOST:PORT`` or ``local:N``).

The study is cut into the same self-contained tasks as in-process
(:class:`navctl.controller.studies.ensemble.Task`: a few blocks of runs with their own random
streams), and each runs on a worker with :func:`navctl.controller.studies.ensemble.run_task`. A
run's numbers depend only on its block's seed, so a seed gives the same numbers in-process, on a
local cluster and on any scheduler. A worker that dies mid-task loses only its tasks: the
scheduler gives them to another worker (Dask's own rescheduling; a task is given up only after
it has killed three workers).

The workers must run the same navctl (a lab installs it on the cluster's nodes, see the
README). ``local:N`` starts N worker processes of one thread each, and each task runs on one
numba thread, so N workers use N cores (NUMBA_NUM_THREADS in a LocalCluster's environment
comes too late: the worker has imported numba by then). A remote worker's tasks use what its
numba allows: start workers with NUMBA_NUM_THREADS=1 and one Dask thread each.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from navctl.controller import signals
from navctl.controller.studies.ensemble import Executor, Outputs, Task, run_task
from navctl.hardware.errors import ConfigError

log = logging.getLogger(__name__)

MAX_LOCAL_WORKERS = 256
CONNECT_TIMEOUT_S = 20.0
INSTALL_HINT = "pip install 'navctl[cluster]'"


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ConfigError(f"--scheduler needs dask.distributed: {INSTALL_HINT}") from None
    return distributed


def max_local_workers() -> int:
    """The most workers ``local:N`` starts: one per core of this machine (more only queue)."""
    return max(1, min(os.cpu_count() or 1, MAX_LOCAL_WORKERS))


def parse_address(address: str) -> tuple[str, int | str]:
    """("local", N) or ("tcp", address); ConfigError naming what is allowed otherwise."""
    if address.startswith("local:"):
        text = address.removeprefix("local:")
        most = max_local_workers()
        if not re.fullmatch(r"[0-9]{1,4}", text) or not 1 <= int(text) <= most:
            raise ConfigError(f"--scheduler {address!r}: local:N needs a whole number of "
                              f"workers N in [1, {most}] (the cores of this machine)")
        return "local", int(text)
    if address.startswith("tcp://") and len(address) > len("tcp://"):
        return "tcp", address
    raise ConfigError(f"--scheduler {address!r}: give tcp://HOST:PORT (a Dask scheduler) or "
                      "local:N (N local worker processes)")


@contextlib.contextmanager
def connect(address: str) -> Iterator[Executor]:
    """An executor that runs the tasks on the cluster at ``address`` (see the module
    docstring); the local cluster, if any, is shut down on leaving."""
    kind, value = parse_address(address)
    distributed = _distributed()
    with contextlib.ExitStack() as stack:
        if kind == "local":
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=value, threads_per_worker=1, processes=True, dashboard_address=None,
                silence_logs=logging.ERROR))
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(value,
                                                                timeout=CONNECT_TIMEOUT_S))
            except OSError as exc:
                raise ConfigError(f"--scheduler {value}: no Dask scheduler answers there "
                                  f"({exc})") from None
            except Exception as exc:  # it answered, but not as Dask does (garbage, a web server)
                log.warning("--scheduler %s: the handshake failed", value, exc_info=True)
                raise ConfigError(f"--scheduler {value}: what answers there is not a Dask "
                                  f"scheduler ({type(exc).__name__}: "
                                  f"{str(exc).splitlines()[0][:120] if str(exc) else ''})"
                                  ) from None
        client.run(load_kernel)  # every worker now, not inside the first tasks
        log.info("dask: %s, %d workers", address, len(client.scheduler_info()["workers"]))
        yield executor_of(client, threads=1 if kind == "local" else None)


def load_kernel() -> None:
    """Load (or compile) the ensemble kernel in this process: one run of one step."""
    from navctl.controller.studies.ensemble import Condition, EnsembleSettings, make_tasks

    tasks, _ = make_tasks([Condition("onoff", 63.0, 30.0)],
                          EnsembleSettings(runs=1, max_duration_s=0.5), seed=0)
    run_task(tasks[0])


def executor_of(client: Any, threads: int | None = None) -> Executor:
    """An executor on a connected ``distributed.Client``; ``threads``: numba threads per task
    (default: what the worker's numba allows, NUMBA_NUM_THREADS where it was started)."""
    distributed = _distributed()

    def run(tasks: Sequence[Task], done: Callable[[int], None]) -> list[Outputs]:
        futures = client.map(run_task, list(tasks), pure=False, threads=threads)
        index = {future.key: i for i, future in enumerate(futures)}
        pending = set(futures)
        try:
            while pending:  # polling for signals between the waits (a safe point)
                signals.check()
                finished = {f for f in pending if f.done()}
                if not finished:
                    with contextlib.suppress(distributed.TimeoutError, TimeoutError):
                        distributed.wait(list(pending), timeout=signals.SLICE_S * 4,
                                         return_when="FIRST_COMPLETED")
                    continue
                for future in finished:
                    pending.discard(future)
                    done(index[future.key])
            return list(client.gather(futures))
        except BaseException:
            client.cancel(futures)
            raise

    return run

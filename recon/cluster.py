"""The pipeline's work on a Dask cluster (``dask scheduler`` + ``dask worker`` processes, Dask *distributed*).

Without a cluster the pipeline runs in this process (:func:`recon.pipeline.run_pipeline`'s per-view thread
pool). With one, the process that runs a shoot's pipeline (``hairbooth run``/``batch``, the daemon's pipeline
worker) stays the *driver*: it checks and writes the stage records (``recon/stages/<stage>.json``, still the
source of truth) and submits the work as tasks — one per view for the per-view stages (segment, orient,
stereo), one for each whole-shoot stage (cloud, hairstyle, export). Tasks take and return small values
(paths, a view's calibration, pixel counts); the images, maps and clouds move as files in the shoot folder,
which every worker must see at the same path (one machine, or a shared file system). Each task writes its
outputs through a temporary file and a rename, so a task rerun on another worker (Dask reruns the tasks of a
worker that died, ``distributed.scheduler.allowed-failures`` times) overwrites whole files only.

:class:`Cluster` is the driver's handle: :func:`connect` (a scheduler address or a scheduler file, bounded
wait, one-line :class:`ClusterError`), :meth:`Cluster.map` / :meth:`Cluster.call` (submit, wait with a
heartbeat to the caller's progress — the capture queue cancels a job by raising from it — and cancel every
task of the call when anything raises). A cancelled task that already runs finishes on its worker (Python
cannot interrupt it) and its result is dropped.
"""

from __future__ import annotations

import json
import logging
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from recon.errors import ReconError

if TYPE_CHECKING:
    from distributed import Client, Future

__all__ = ["Cluster", "ClusterError", "ClusterPipeline", "SchedulerSpec", "connect"]

log = logging.getLogger(__name__)

#: Seconds between the heartbeats that a waiting driver sends to its progress callback.
HEARTBEAT_S = 0.5
#: Seconds between two looks at the tasks' states.
POLL_S = 0.05


class ClusterError(ReconError, ConnectionError):
    """No Dask scheduler to submit to: an unreachable address, a missing or unreadable scheduler file."""


@dataclass(frozen=True)
class SchedulerSpec:
    """Where the Dask scheduler is: ``address`` (``tcp://HOST:PORT``) or ``file`` (what ``dask scheduler
    --scheduler-file F`` writes), exactly one; ``timeout_s``: how long connecting may take, in seconds."""

    address: str | None = None
    file: Path | None = None
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if (self.address is None) == (self.file is None):
            raise ClusterError("give the Dask scheduler as an address or as a scheduler file, not both or neither")
        if self.address is not None and "://" not in self.address:
            raise ClusterError(f"Dask scheduler address {self.address!r} is not of the form tcp://HOST:PORT")
        if not self.timeout_s > 0:
            raise ClusterError(f"the connection timeout must be > 0 s, got {self.timeout_s!r}")

    def resolve(self) -> str:
        """The scheduler's address (read from the scheduler file when given as one)."""
        if self.address is not None:
            return self.address
        assert self.file is not None
        try:
            address = json.loads(Path(self.file).read_text(encoding="utf-8"))["address"]
        except FileNotFoundError:
            raise ClusterError(f"Dask scheduler file {self.file} does not exist (is `dask scheduler "
                               f"--scheduler-file {self.file}` running?)") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ClusterError(f"Dask scheduler file {self.file} is unreadable: {exc}") from None
        if not isinstance(address, str):
            raise ClusterError(f"Dask scheduler file {self.file} holds no address")
        return address

    def describe(self) -> str:
        return self.address if self.address is not None else f"the scheduler file {self.file}"


def connect(spec: SchedulerSpec) -> Cluster:
    """A :class:`Cluster` on the scheduler ``spec`` names; :class:`ClusterError` when it is not reachable within
    ``spec.timeout_s`` (one line naming the address)."""
    address = spec.resolve()
    from distributed import Client

    try:
        client = Client(address, timeout=spec.timeout_s, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        where = address if spec.file is None else f"{address} (from {spec.file})"
        raise ClusterError(f"cannot reach the Dask scheduler at {where} within {spec.timeout_s:g} s "
                           f"({'timed out' if 'Timed out' in str(exc) else type(exc).__name__}; is it running?)") from None
    log.info("connected to the Dask scheduler at %s (%d workers)", address, len(client.scheduler_info()["workers"]))
    return Cluster(client, address)


Heartbeat = Callable[[int, int], None]
"""``heartbeat(done, total)``, called while a driver waits; raising from it cancels the call's tasks."""


class Cluster:
    """The driver's handle on a Dask cluster (see the module docstring). Thread-safe: several shoots' drivers
    (``hairbooth batch``) share one."""

    def __init__(self, client: Client, address: str) -> None:
        self.client = client
        self.address = address

    def workers(self) -> int:
        return len(self.client.scheduler_info()["workers"])

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def map(self, label: str, fn: Callable[..., Any], items: Sequence[Any], *args: Any,
            done: Callable[[int, Any], None] = lambda i, r: None, heartbeat: Heartbeat = lambda d, t: None) -> list[Any]:
        """``[fn(*args, item) for item in items]`` as one task per item; results in order.

        ``done(i, result)`` is called as each task ends (in the caller's thread), ``heartbeat`` every
        :data:`HEARTBEAT_S` while it waits. A task's exception is raised here (the other tasks cancelled); so is
        one raised by ``done`` or ``heartbeat``.
        """
        tag = uuid.uuid4().hex[:12]
        futures = [self.client.submit(fn, *args, item, key=f"{label}-{i}-{tag}", pure=False)
                   for i, item in enumerate(items)]
        return self._gather(futures, done, heartbeat)

    def call(self, label: str, fn: Callable[..., Any], *args: Any, heartbeat: Heartbeat = lambda d, t: None) -> Any:
        """``fn(*args)`` as one task; its result (see :meth:`map` for ``heartbeat`` and failures)."""
        future = self.client.submit(fn, *args, key=f"{label}-{uuid.uuid4().hex[:12]}", pure=False)
        return self._gather([future], lambda i, r: None, heartbeat)[0]

    def _gather(self, futures: list[Future], done: Callable[[int, Any], None], heartbeat: Heartbeat) -> list[Any]:
        # polled: distributed.wait() needs a default client, and the drivers share this one without making it so
        out: list[Any] = [None] * len(futures)
        pending = dict(enumerate(futures))
        beat = time.monotonic()
        try:
            while pending:
                finished = [i for i, f in pending.items() if f.done()]
                for i in finished:
                    f = pending.pop(i)
                    out[i] = f.result()  # a task's exception is raised here
                    # forgotten at once: the scheduler would recompute a held result lost with its worker
                    f.release()
                    done(i, out[i])
                if not finished:
                    if time.monotonic() - beat >= HEARTBEAT_S:
                        heartbeat(len(futures) - len(pending), len(futures))
                        beat = time.monotonic()
                    time.sleep(POLL_S)
            return out
        finally:
            left = [f for f in futures if not f.done()]
            if left:
                self.client.cancel(left)
                log.info("cancelled %d Dask task(s)", len(left))
            for f in futures:
                f.release()


class ClusterPipeline:
    """The capture daemon's pipeline (a :class:`capture.pipeline.Pipeline`) with each job's work on the cluster
    ``spec`` names: :func:`recon.pipeline.run_shoot` with a :class:`Cluster`, connected at the first job (and
    again after a job that found the scheduler gone). A job that cannot reach the scheduler fails with the one
    line of :class:`ClusterError`; the shoot's stage records let a later rerun continue where it stopped."""

    def __init__(self, spec: SchedulerSpec) -> None:
        self.spec = spec
        self._cluster: Cluster | None = None

    def __call__(self, shoot_dir: Path, progress: Callable[..., None], *, force: tuple[str, ...] = ()) -> dict[str, Any]:
        from recon.pipeline import run_shoot

        if self._cluster is None:
            self._cluster = connect(self.spec)
        try:
            return run_shoot(shoot_dir, progress, force=force, cluster=self._cluster)
        except OSError:  # the scheduler went away (CommClosedError is an OSError): connect anew next time
            self.close()
            raise

    def close(self) -> None:
        cluster, self._cluster = self._cluster, None
        if cluster is not None:
            cluster.close()

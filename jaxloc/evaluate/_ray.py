"""Spreading evaluation tasks over a Ray cluster (the ``jaxloc[dist]`` extra).

``--ray auto`` (or ``ray://host:port``, ``host:port``) connects to an existing cluster;
``--ray local`` starts a private local instance (what the tests use). Each task — the
runs of one sequence that share a compiled scan, or one sweep batch — is one Ray task;
workers write their run folders directly, so the output folder must be on a file
system the workers share (true for a local instance and NFS-mounted clusters).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

from jaxloc.errors import JaxlocError

__all__ = ["ray_available", "ray_map"]


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def ray_map(fn: Callable, items: Sequence, address: str, *, num_cpus: float = 1.0) -> Iterator[tuple[int, object]]:
    """Run ``fn(item)`` for every item as Ray tasks; yield ``(index, result)`` as they
    finish. A :class:`JaxlocError` raised in a worker is re-raised here unchanged."""
    try:
        import ray
    except ImportError:
        raise JaxlocError("--ray", "Ray is not installed (pip install 'jaxloc[dist]')") from None
    started = False
    if not ray.is_initialized():
        try:
            if address == "local":
                ray.init(include_dashboard=False, log_to_driver=False, num_cpus=None)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise JaxlocError("--ray", f"cannot connect to a Ray cluster at {address!r}: {str(e).splitlines()[0]}") from None
        started = True
    try:
        remote = ray.remote(num_cpus=num_cpus)(fn)
        refs = {remote.remote(it): i for i, it in enumerate(items)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                try:
                    value = ray.get(r)
                except ray.exceptions.RayTaskError as e:
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, JaxlocError):
                        raise JaxlocError(cause.path, cause.problem) from None
                    raise
                yield refs[r], value
    finally:
        if started:
            ray.shutdown()

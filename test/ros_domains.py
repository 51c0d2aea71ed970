"""A ROS domain of a harness's own: locked on this machine, and checked free on the graph.

Every test harness (the conftest.py fixtures, the benchmarks) takes its domains here, so two
pytest workers, two suites of two work trees, a benchmark and a user's graph on the same
machine never share one:

* a lock file per domain (``flock``, held while the domain is in use, dropped by the kernel
  when the process ends, even by SIGKILL) keeps the harnesses of this machine apart, also
  between tests, when a domain has no node on it;
* the ``magcal session``'s own check (:func:`magcal_node.cli.ros_graph.nodes_on_domain`, a
  probe node that watches the domain for ``DOMAIN_CHECK_S``) refuses a domain where other
  nodes run: a session, a graph of someone else's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import os
import pathlib
import random
import tempfile
from typing import IO, Iterator, Optional

#: Domains handed out: the ones ``magcal session`` draws from (0, the default, is left out).
DOMAINS = range(1, 102)
#: Where the lock files live (one empty file per domain, shared by every user of this host).
LOCK_DIR = pathlib.Path(tempfile.gettempdir()) / 'magcal-ros-domains'


class NoFreeDomainError(RuntimeError):
    """Every candidate ROS domain was locked by another harness or had nodes on it."""


@dataclasses.dataclass
class Reservation:
    """A ROS domain held by this process until :meth:`release`."""

    domain: int
    _lock: Optional[IO[str]]

    def release(self) -> None:
        """Drop the lock: another harness may take the domain from now on."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def _lock(domain: int) -> Optional[IO[str]]:
    """Return the open, exclusively locked lock file of ``domain``, or None if it is held."""
    LOCK_DIR.mkdir(mode=0o777, parents=True, exist_ok=True)
    handle = open(LOCK_DIR / f'{domain}.lock', 'a')
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def nodes_on_domain(domain: int) -> list[str]:
    """Return the nodes seen on ``domain`` by the session's check; the environment is kept."""
    from magcal_node.cli.ros_graph import nodes_on_domain

    before = os.environ.get('ROS_DOMAIN_ID')
    try:
        return nodes_on_domain(domain)
    finally:
        if before is None:
            os.environ.pop('ROS_DOMAIN_ID', None)
        else:
            os.environ['ROS_DOMAIN_ID'] = before


def reserve(attempts: int = 8) -> Reservation:
    """Lock a ROS domain no other harness holds and on which no node runs; return it.

    Candidates come in a random order of this process's own, so that processes starting
    together try different domains first. The probe runs on localhost unless the
    environment's ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise. Raises
    :class:`NoFreeDomainError` after ``attempts`` domains in use.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    candidates = random.Random(os.getpid() ^ random.getrandbits(32)).sample(
        DOMAINS, len(DOMAINS))
    busy: list[str] = []
    for domain in candidates:
        handle = _lock(domain)
        if handle is None:
            continue
        others = nodes_on_domain(domain)
        if not others:
            return Reservation(domain, handle)
        handle.close()
        busy.append(f'{domain} ({", ".join(others[:2])})')
        if len(busy) >= attempts:
            break
    raise NoFreeDomainError('no free ROS domain for the test harness: '
                            + ('; '.join(busy) if busy else 'every domain is locked'))


@contextlib.contextmanager
def reserved() -> Iterator[int]:
    """Hold a free ROS domain for the ``with`` block; yield its id."""
    reservation = reserve()
    try:
        yield reservation.domain
    finally:
        reservation.release()

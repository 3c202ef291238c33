"""The control lease on a clock the test turns: expiry, renewal, release, admin takeover, and
the record of leases that lapsed."""

from __future__ import annotations

import pytest

from server.auth import Principal, Role
from server.lease import ControlLease
from twin.errors import Conflict


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


OPERATOR = Principal(2, "operator-1", Role.OPERATOR)
OTHER = Principal(3, "plc-gateway", Role.OPERATOR)
ADMIN = Principal(1, "admin", Role.ADMIN)


def test_a_lease_lapses_unrenewed_and_is_reported_once():
    clock = Clock()
    lease = ControlLease(10.0, clock)
    held, _ = lease.acquire(OPERATOR)
    clock.now += 9.9
    with pytest.raises(Conflict, match="held by 'operator-1'"):
        lease.acquire(OTHER)
    lease.renew(held.id, OPERATOR)  # another 10 s from now
    clock.now += 9.9
    lease.require(OPERATOR, held.id)
    clock.now += 0.2  # 10.1 s since the renewal: gone
    assert lease.current() is None and lease.lapsed() == ["operator-1"]
    assert lease.lapsed() == []  # reported once
    with pytest.raises(Conflict, match="expired or taken over"):
        lease.renew(held.id, OPERATOR)
    taken, previous = lease.acquire(OTHER)
    assert previous is None and taken.holder == "plc-gateway"


def test_only_an_admin_takes_over_and_a_release_frees_it():
    clock = Clock()
    lease = ControlLease(10.0, clock)
    held, _ = lease.acquire(OPERATOR)
    with pytest.raises(Conflict):
        lease.acquire(OTHER, takeover=True)  # not an admin
    taken, previous = lease.acquire(ADMIN, takeover=True)
    assert previous == "operator-1"
    with pytest.raises(Conflict):
        lease.require(OPERATOR, held.id)
    lease.release(taken.id, ADMIN)
    assert lease.current() is None and lease.lapsed() == []  # released, not lapsed

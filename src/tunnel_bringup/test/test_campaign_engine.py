"""The local Ray start of a campaign (a fake ray module: no Ray processes)."""

from __future__ import annotations

import pytest

from tunnel_bringup import campaign_engine


class FakeRay:
    """Fails ``failures`` starts the way Ray does when its raylet registers too late."""

    def __init__(self, failures: int, message: str = "The current node timed out during startup. This could "
                 "happen because some of the raylet failed to startup or the GCS has become overloaded."):
        self.failures, self.message = failures, message
        self.inits: list[dict] = []
        self.shutdowns = 0

    def init(self, **kwargs):
        self.inits.append(kwargs)
        if len(self.inits) <= self.failures:
            raise Exception(self.message)  # what Ray raises

    def shutdown(self):
        self.shutdowns += 1


def test_a_local_start_that_timed_out_is_tried_once_more_on_loopback():
    ray, said = FakeRay(failures=1), []
    campaign_engine.start_local(ray, 2, said.append)
    assert len(ray.inits) == 2 and ray.shutdowns == 1 and len(said) == 1 and "again" in said[0]
    assert all(k["num_cpus"] == 2 and k["_node_ip_address"] == "127.0.0.1" for k in ray.inits)


def test_a_start_that_keeps_timing_out_or_fails_otherwise_raises():
    with pytest.raises(Exception, match="timed out during startup"):
        campaign_engine.start_local(FakeRay(failures=campaign_engine.START_ATTEMPTS), 1, lambda _: None)
    other = FakeRay(failures=1, message="no space left on device")
    with pytest.raises(Exception, match="no space left"):
        campaign_engine.start_local(other, 1, lambda _: None)
    assert len(other.inits) == 1  # not retried

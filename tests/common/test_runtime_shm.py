"""Publisher's shared-memory hand-over of split payloads: delivered to SHM and non-SHM peers, full pool."""

import numpy as np
import pytest
from helpers import endpoint, free_port

from forksense.config import ServiceSettings
from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header
from node.runtime import Service, _ShmOut
from node.session import ZenohSettings


def service(name: str, shm: bool, pool_mib: int = 64, listen=(), connect=()) -> Service:
    z = ZenohSettings(
        listen=[endpoint(p) for p in listen], connect=[endpoint(p) for p in connect], shm_enabled=shm,
        shm_publish_pool_mib=pool_mib,
    )  # fmt: skip
    return Service(name, ServiceSettings(zenoh=z, log_level="WARNING")).open()


def received(rx_shm: bool, array: np.ndarray, tx_pool_mib: int = 64) -> tuple[list[np.ndarray], Service]:
    port = free_port()
    rx = service("rx", rx_shm, listen=[port])
    tx = service("tx", True, tx_pool_mib, connect=[port])
    try:
        sub = rx.subscriber("frame", depth=8, sensor="front")
        pub = tx.publisher("frame", sensor="front")
        got: list[np.ndarray] = []
        for _ in range(200):  # until the link is up and three have arrived
            pub.put(codec.split(Frame(header=Header(valid=True), sensor="front"), {"input": array}))
            while (m := sub.recv(timeout_s=0.05)) is not None:
                got.append(np.array(codec.from_tensor(m.input)))
            if len(got) >= 3:
                break
        return got, tx
    finally:
        tx.close()
        rx.close()


@pytest.mark.parametrize("rx_shm", [True, False], ids=["shm peer", "peer without shm"])
def test_split_frames_arrive_whole_through_shared_memory_or_not(rx_shm):
    array = np.random.default_rng(0).random((4, 64, 512), dtype=np.float32)  # 512 KiB: over MIN_BYTES
    got, tx = received(rx_shm, array)
    assert len(got) >= 3
    for g in got:
        np.testing.assert_array_equal(g, array)
    assert tx.counters["shm_fallback:frame"] == 0
    assert tx.shm is not None


def test_a_payload_larger_than_the_pool_goes_as_bytes_and_is_counted():
    array = np.zeros((5 << 20) // 4 * 4, np.float32)  # 20 MiB > the 16 MiB pool
    got, tx = received(True, array, tx_pool_mib=16)
    assert tx.settings.zenoh.shm_publish_pool_mib == 16
    assert len(got) >= 3 and all(g.size == array.size for g in got)
    assert tx.counters["shm_fallback:frame"] >= 3


def test_small_payloads_and_shm_off_use_plain_bytes():
    out = _ShmOut(16 << 20)
    assert out.buffer(b"x" * 100) is None
    assert out.buffer(b"x" * _ShmOut.MIN_BYTES) is not None
    off = Service("off", ServiceSettings(zenoh=ZenohSettings(shm_enabled=False), log_level="WARNING"))
    assert off.shm is None
    no_pool = ZenohSettings(shm_enabled=True, shm_publish_pool_mib=0)
    assert Service("none", ServiceSettings(zenoh=no_pool, log_level="WARNING")).shm is None

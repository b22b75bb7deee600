"""No sensor starves in the pairer when the sensors' capture phases differ and the model is slower
than the scan period (the CPU demo: two simulated sensors 158 ms apart in phase, 400 ms period, a batch
takes longer than the period). Pure: the inference loop is simulated on a virtual clock."""

from __future__ import annotations

import random

import pytest

from services.inference.pairing import MS, Pairer, PairingConfig

F, R = "front", "rear_down"
PERIOD_MS = 400.0


def simulate(phase_ms: dict[str, float], batch_ms, duration_ms: float = 60_000.0, transit_ms: float = 20.0):
    """The inference service's loop (drain -> poll -> run the batch) over latest-wins rings, on a virtual
    clock. batch_ms(n) is how long a batch of n frames takes. Returns the pairer, per sensor the (time its
    segmentation is out, capture stamp) of each frame that went through the model, and per sensor the
    longest run of batches that left it out while it had a frame waiting."""
    pairer: Pairer[None] = Pairer(PairingConfig(sensors=(F, R)))
    arrivals = sorted(
        (phase + k * PERIOD_MS + transit_ms, s, phase + k * PERIOD_MS)
        for s, phase in phase_ms.items()
        for k in range(int(duration_ms / PERIOD_MS))
    )
    served: dict[str, list[tuple[float, float]]] = {F: [], R: []}
    waiting: set[str] = set()
    skipped, worst_skipped = {F: 0, R: 0}, {F: 0, R: 0}
    now, i = 0.0, 0
    while now < duration_ms:
        ring: dict[str, float] = {}  # depth-1 ring per sensor: the newest frame that arrived
        while i < len(arrivals) and arrivals[i][0] <= now:
            _, sensor, stamp = arrivals[i]
            ring[sensor] = stamp
            i += 1
        for sensor, stamp in ring.items():
            if pairer.offer(sensor, int(stamp * MS), int(now * MS), None):
                waiting.add(sensor)
        batch = pairer.poll(int(now * MS))
        if batch is None:
            now += 5.0  # the loop's idle wait
            continue
        now += batch_ms(len(batch.frames))
        for p in batch.frames:
            served[p.sensor].append((now, p.stamp_ns / MS))
        for sensor in list(waiting):
            if sensor in batch.sensors:
                waiting.discard(sensor)
                skipped[sensor] = 0
            else:
                skipped[sensor] += 1
                worst_skipped[sensor] = max(worst_skipped[sensor], skipped[sensor])
    return pairer, served, worst_skipped


def worst_age_ms(out: list[tuple[float, float]]) -> float:
    """The oldest a sensor's latest segmentation got: just before the next one came out."""
    return max((nxt[0] - prev[1] for prev, nxt in zip(out, out[1:], strict=False)), default=float("inf"))


def jittered(single_ms: float, seed: int):
    rng = random.Random(seed)
    return lambda n: single_ms * n * rng.uniform(0.8, 1.2)  # a CPU: a batch of 2 costs two of 1


@pytest.mark.parametrize("offset_ms", [60.0, 100.0, 158.0, 200.0, 300.0])
@pytest.mark.parametrize("single_ms", [300.0, 400.0, 600.0, 800.0])
def test_out_of_phase_sensors_never_starve_under_load(offset_ms, single_ms):
    """Stamps never within tolerance, the model slower than the scan period: every batch is partial.
    A pairer that took the older pending frame each time would let the other sensor's waiting frame be
    superseded unused, batch after batch; a sensor with a frame waiting sits out one batch at most."""
    pairer, served, worst_skipped = simulate({F: 37.7, R: 37.7 + offset_ms}, jittered(single_ms, seed=1))
    assert max(worst_skipped.values()) <= 1, worst_skipped
    # out of one batch at most: age <= transit + period + the longest 3 batches (left out, own, its wait)
    bound_ms = 20 + PERIOD_MS + 3 * 2 * single_ms * 1.2
    for sensor in (F, R):
        assert worst_age_ms(served[sensor]) <= bound_ms, (sensor, worst_age_ms(served[sensor]))
    n_front, n_rear = len(served[F]), len(served[R])
    assert min(n_front, n_rear) >= 0.5 * max(n_front, n_rear), (n_front, n_rear)
    assert pairer.counters["paired"] == 0


def test_the_issues_phase_offset_stays_within_the_cpu_profiles_accepted_age():
    """The CPU demo's case: the simulated sensors 158 ms apart in phase, here 400 ms +-20 % per frame
    through the model; the CPU profile accepts 5 s without a segmentation."""
    _, served, _ = simulate({F: 37.7, R: 196.1}, jittered(400.0, seed=1))
    for sensor in (F, R):
        assert worst_age_ms(served[sensor]) < 5000.0, (sensor, worst_age_ms(served[sensor]))


def test_in_phase_sensors_still_pair():
    """Stamps 10 ms apart: (almost) every batch is a pair; the overdue rule does not get in the way."""
    pairer, served, worst_skipped = simulate({F: 37.7, R: 47.7}, jittered(500.0, seed=2))
    assert pairer.counters["batches"] > 50
    assert pairer.counters["paired"] >= pairer.counters["batches"] - 1
    assert pairer.counters["partial_unaligned"] == 0
    assert abs(len(served[F]) - len(served[R])) <= 1 and max(worst_skipped.values()) <= 1


def test_an_overdue_frame_joins_the_next_partial_batch():
    """The step that starved rear_down: it loses the oldest-first choice, the model runs front alone for
    longer than the deadline, and its waiting frame is superseded. Its newer frame now joins the batch."""
    pairer: Pairer[str] = Pairer(PairingConfig(sensors=(F, R)))
    pairer.offer(F, 1000 * MS, 1000 * MS, "f1000")
    pairer.offer(R, 1158 * MS, 1001 * MS, "r1158")
    first = pairer.poll(1001 * MS)
    assert [p.item for p in first.frames] == ["f1000"] and first.reason == "unpaired"  # r1158 may pair
    # the model ran 600 ms; meanwhile both sensors delivered again and r1158 was superseded unused
    pairer.offer(F, 1400 * MS, 1601 * MS, "f1400")
    pairer.offer(R, 1558 * MS, 1602 * MS, "r1558")
    batch = pairer.poll(1602 * MS)
    assert [p.item for p in batch.frames] == ["f1400", "r1558"]
    assert batch.reason == "unaligned" and batch.missing == () and batch.partial
    assert pairer.counters["overdue_rear_down"] == 1 and pairer.counters["partial_unaligned"] == 1
    assert pairer.counters["paired"] == 0 and pairer.pending == 0


def test_deadline_counts_from_when_the_sensor_began_waiting():
    """A superseding frame does not restart its sensor's wait for a partner."""
    pairer: Pairer[str] = Pairer(PairingConfig(sensors=(F, R), deadline_ms=50))
    pairer.offer(F, 1000 * MS, 1000 * MS, "f1000")
    pairer.offer(F, 1100 * MS, 1040 * MS, "f1100")
    assert pairer.wait_ns(1040 * MS) == 10 * MS
    assert pairer.poll(1049 * MS) is None
    batch = pairer.poll(1050 * MS)
    assert [p.item for p in batch.frames] == ["f1100"] and batch.reason == "deadline"
    # served: the next frame waits afresh
    pairer.offer(F, 1200 * MS, 1200 * MS, "f1200")
    assert pairer.wait_ns(1200 * MS) == 50 * MS


def test_a_fresh_newer_frame_still_waits_for_its_own_partner():
    """Only frames whose sensor waited past the deadline join: a newer frame that just came may still pair."""
    pairer: Pairer[str] = Pairer(PairingConfig(sensors=(F, R)))
    pairer.offer(F, 1000 * MS, 1000 * MS, "f1000")
    pairer.offer(R, 1100 * MS, 1030 * MS, "r1100")
    assert [p.item for p in pairer.poll(1060 * MS).frames] == ["f1000"]  # F waited 60 ms, R only 30
    pairer.offer(F, 1110 * MS, 1070 * MS, "f1110")
    batch = pairer.poll(1070 * MS)
    assert [p.item for p in batch.frames] == ["f1110", "r1100"] and batch.reason == "paired"

"""Table tests of the pairer: each case is a script of arrivals and polls with the batches expected."""

from __future__ import annotations

import pytest

from services.inference.pairing import MS, Pairer, PairingConfig

F, R = "front", "rear_down"


def run(events, **cfg):
    """Events: ("offer", sensor, stamp_ms, at_ms) or ("poll", at_ms). Returns batches and the pairer."""
    pairer = Pairer(PairingConfig(**cfg))
    out = []
    for ev in events:
        if ev[0] == "offer":
            _, sensor, stamp_ms, at_ms = ev
            pairer.offer(sensor, int(stamp_ms * MS), int(at_ms * MS), item=(sensor, stamp_ms))
        else:
            batch = pairer.poll(int(ev[1] * MS))
            if batch is not None:
                out.append(([f.item for f in batch.frames], batch.missing, batch.reason))
        assert pairer.pending <= len(pairer.config.sensors)  # the queue never grows
    return out, pairer


# (name, events, expected batches [(items, missing, reason)], expected counters subset)
CASES = [
    (
        "in tolerance",
        [("offer", F, 1000, 1010), ("poll", 1010), ("offer", R, 1030, 1040), ("poll", 1040)],
        [([(F, 1000), (R, 1030)], (), "paired")],
        {"paired": 1, "batches": 1},
    ),
    (
        "exactly at tolerance pairs",
        [("offer", R, 1050, 1060), ("offer", F, 1000, 1061), ("poll", 1061)],
        [([(F, 1000), (R, 1050)], (), "paired")],
        {"paired": 1},
    ),
    (
        "waits before the deadline",
        [("offer", F, 1000, 1010), ("poll", 1059)],
        [],
        {},
    ),
    (
        "late partner: deadline runs the other alone",
        [("offer", F, 1000, 1010), ("poll", 1060), ("offer", R, 1000, 1100), ("poll", 1100)],
        [([(F, 1000)], (R,), "deadline"), ([(R, 1000)], (F,), "unpaired")],
        {"partial_deadline": 1, "partial_unpaired": 1, "missing_rear_down": 1, "missing_front": 1},
    ),
    (
        "missing sensor: every frame alone after the deadline",
        [("offer", F, 1000, 1000), ("poll", 1050), ("offer", F, 1100, 1100), ("poll", 1149), ("poll", 1150)],
        [([(F, 1000)], (R,), "deadline"), ([(F, 1100)], (R,), "deadline")],
        {"partial_deadline": 2, "missing_rear_down": 2},
    ),
    (
        "out of tolerance: older runs alone at once, newer waits",
        [("offer", F, 1000, 1000), ("offer", R, 1100, 1001), ("poll", 1001), ("poll", 1002)],
        [([(F, 1000)], (R,), "unpaired")],
        {"partial_unpaired": 1},
    ),
    (
        "latest wins: superseded frame counted",
        [("offer", F, 1000, 1000), ("offer", F, 1100, 1020), ("offer", R, 1100, 1030), ("poll", 1030)],
        [([(F, 1100), (R, 1100)], (), "paired")],
        {"skip_superseded": 1, "paired": 1},
    ),
    (
        "out of order stamp skipped",
        [("offer", F, 1100, 1000), ("offer", F, 1000, 1001), ("offer", R, 1100, 1002), ("poll", 1002)],
        [([(F, 1100), (R, 1100)], (), "paired")],
        {"skip_out_of_order": 1},
    ),
    (
        "out of order after use skipped",
        [
            ("offer", F, 1100, 1000),
            ("offer", R, 1100, 1001),
            ("poll", 1001),
            ("offer", R, 1050, 1002),
            ("poll", 1100),
        ],
        [([(F, 1100), (R, 1100)], (), "paired")],
        {"skip_out_of_order": 1},
    ),
    (
        "duplicate stamps skipped",
        [
            ("offer", F, 1000, 1000),
            ("offer", F, 1000, 1001),
            ("offer", R, 1000, 1002),
            ("poll", 1002),
            ("offer", R, 1000, 1003),
            ("poll", 1100),
        ],
        [([(F, 1000), (R, 1000)], (), "paired")],
        {"skip_duplicate": 2, "paired": 1},
    ),
    (
        "clock jumps back on both sensors: pairing resumes",
        [
            ("offer", F, 90_000, 1000),
            ("offer", R, 90_000, 1001),
            ("poll", 1001),
            ("offer", F, 500, 1100),
            ("offer", R, 510, 1101),
            ("poll", 1101),
        ],
        [([(F, 90_000), (R, 90_000)], (), "paired"), ([(F, 500), (R, 510)], (), "paired")],
        {"clock_jump": 2, "paired": 2},
    ),
    (
        "clock jump on one sensor: it runs alone, the other is not blocked",
        [
            ("offer", F, 90_000, 1000),
            ("offer", R, 90_000, 1001),
            ("poll", 1001),
            ("offer", F, 500, 1100),
            ("poll", 1100),
            ("offer", R, 90_100, 1101),
            ("poll", 1150),
            ("poll", 1151),
        ],
        [
            ([(F, 90_000), (R, 90_000)], (), "paired"),
            ([(F, 500)], (R,), "unpaired"),
            ([(R, 90_100)], (F,), "deadline"),
        ],
        {"clock_jump": 1},
    ),
    (
        "unknown sensor skipped",
        [("offer", "roof", 1000, 1000), ("poll", 2000)],
        [],
        {"skip_unknown_sensor": 1},
    ),
]


@pytest.mark.parametrize("events,expected,counters", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_pairing_table(events, expected, counters):
    batches, pairer = run(events)
    assert batches == expected
    for key, value in counters.items():
        assert pairer.counters[key] == value, key


def test_tolerance_and_deadline_are_config():
    events = [("offer", F, 1000, 1000), ("offer", R, 1020, 1005), ("poll", 1005)]
    assert run(events, tolerance_ms=10)[0] == [([(F, 1000)], (R,), "unpaired")]
    assert run([("offer", F, 1000, 1000), ("poll", 1010)], deadline_ms=10)[0][0][2] == "deadline"


def test_wait_ns_tells_the_loop_when_the_deadline_falls():
    pairer = Pairer(PairingConfig(deadline_ms=50))
    assert pairer.wait_ns(0) is None
    pairer.offer(F, 0, 10 * MS, None)
    assert pairer.wait_ns(20 * MS) == 40 * MS
    assert pairer.wait_ns(90 * MS) == 0


def test_every_offer_is_accounted_for():
    """Each accepted frame ends in a batch or as superseded; each rejected one as a counted skip."""
    import random

    rng = random.Random(7)
    pairer = Pairer(PairingConfig())
    offered = used = 0
    t = 0
    for _ in range(2000):
        t += rng.randint(0, 40)
        sensor = rng.choice((F, R, "roof"))
        pairer.offer(sensor, (t + rng.randint(-200, 60)) * MS, t * MS, None)
        offered += 1
        batch = pairer.poll(t * MS)
        used += len(batch.frames) if batch else 0
    skips = sum(v for k, v in pairer.counters.items() if k.startswith("skip_"))
    assert offered == used + skips + pairer.pending


def test_bad_config_refused():
    with pytest.raises(ValueError, match="distinct"):
        PairingConfig(sensors=(F, F))
    with pytest.raises(ValueError):
        PairingConfig(tolerance_ms=1, colour="red")

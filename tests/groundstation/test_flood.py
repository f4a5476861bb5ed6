"""The ground station under key flooding, over a real Zenoh session on loopback: 20k distinct keys
(unknown keys, other vehicles, other stage names, liveliness tokens) leave every table it keeps
capped and counted, and it still shows the real vehicle's proposal that follows the flood."""

from __future__ import annotations

import threading

import zenoh
from nsl_groundstation.app import GroundConfig, main
from nsl_groundstation.bounds import OTHER_KEYS, BoundedCounter, DistinctRecent, KeyAdmission
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_schemas import Health, Keys, Proposal, encode
from rich.console import Console

K = Keys("uav0")


def test_twenty_thousand_distinct_keys_keep_the_state_bounded(endpoint):
    cfg = GroundConfig(vehicle="all", headless=True, max_frames=1, drain_s=60, health_period_s=3600,
                       max_vehicles=4, max_extra_keys=8, raw=True)
    ready, out = threading.Event(), {}
    console = Console(file=open("/dev/null", "w"), width=160)  # noqa: SIM115 - closed with the process
    t = threading.Thread(target=lambda: out.setdefault("stats", main(cfg, ZenohOptions(listen=[endpoint]), console=console,
                                                                      ready=ready)), daemon=True)
    t.start()
    assert ready.wait(10)
    health = encode(Health(vehicle="uav0", stage="ranker", received=1, processed=1, dropped=0, errors=0))
    with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s:
        s.put(K.health("ranker"), health)  # the real vehicle first: it is admitted
        tokens = [s.liveliness().declare_token(f"nsl/uav0/alive/intruder{i}") for i in range(200)]
        for i in range(6000):
            s.put(f"nsl/uav0/junk/{i}", b"x")  # keys the ground station does not show
        for i in range(6000):
            s.put(f"nsl/v{i}/camera/frame", b"\x00garbage")  # one vehicle id after another
        for i in range(6000):
            s.put(f"nsl/uav0/stage{i}/health", health)  # stage names beyond the pipeline's
        for i in range(1800):
            s.put(f"nsl/uav0/junk/deeper/{i}", b"y")
        s.put(K.proposal, encode(Proposal(status="no_safe_site", mission="safe", frame_id=7)))
        t.join(60)
        for tok in tokens:
            tok.undeclare()
    assert not t.is_alive(), "the ground station did not get to the proposal after the flood"
    st = out["stats"]
    assert st.ended_by == "1 proposal(s)" and st.proposals == 1
    assert sum(st.ignored.values()) == 7800 and len(st.ignored) <= st.ignored.max_keys + 1
    # 3 more vehicles admitted (their garbage counted as malformed), 5997 refused. uav0's 8 extra
    # keys go to whichever of the 200 liveliness tokens and 6000 stage names come first, the rest
    # are refused; token declarations are not ordered with the puts, so some may still be on their
    # way when the proposal ends the run: every stage name is refused or admitted, and no more than
    # the 200 tokens.
    assert st.refused["vehicles"] == 5997
    assert 6000 - 8 <= st.refused["keys"] <= 6000 + 200 - 8
    assert sum(st.malformed.values()) == 3 and len(st.vehicles) <= 4
    assert st.received["nsl.health"] == 1
    assert st.inbox_peak_keys <= 4 * (21 + 8)  # never more rings than admitted keys


def test_bounded_counter_folds_new_keys_into_other():
    c = BoundedCounter(max_keys=3)
    assert [c.add(k) for k in "abc"] == [1, 1, 1]
    assert c.add("d") == 1 and c.add("e") == 2 and c.add("a") == 2
    c["f"] += 5  # plain Counter use lands there too
    assert dict(c) == {"a": 2, "b": 1, "c": 1, OTHER_KEYS: 7}


def test_key_admission_caps_vehicles_and_extra_keys_but_never_own_keys():
    a = KeyAdmission(max_vehicles=2, max_extra_keys=1)
    assert a.admit("uav0", K.proposal) == "" and a.admit("uav1", Keys("uav1").frame) == ""
    assert a.admit("uav2", Keys("uav2").frame) == "vehicles"
    assert a.admit("uav0", "nsl/uav0/x/health") == "" and a.admit("uav0", "nsl/uav0/y/health") == "keys"
    assert a.admit("uav0", K.health("gateway")) == "" and a.admit("uav0", K.alive("ranker")) == ""
    assert a.admit("bad id", "nsl/bad id/x") == "vehicles"
    only = KeyAdmission("uav0")
    assert only.admit("uav1", Keys("uav1").frame) == "vehicles" and only.admit("uav0", K.frame) == ""
    assert a.refused == {"vehicles": 2, "keys": 1}


def test_distinct_recent_counts_with_a_bounded_memory():
    d = DistinctRecent(window=10)
    assert all(d.add(("uav0", i)) for i in range(1000))
    assert not d.add(("uav0", 999)) and len(d) == 1000 and len(list(d)) == 10

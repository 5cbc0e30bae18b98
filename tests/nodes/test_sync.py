"""Observation pairing and staleness (pure logic, no ROS)."""
import pytest

from robossm_ros.nodes.sync import ObservationSync, RateMeter, RollingStats

S = 1_000_000_000


def _put_all(sync, stamp, tag=None):
    for n in ("agentview", "wrist", "joint_states"):
        sync.put(n, stamp, (n, tag if tag is not None else stamp))


def test_realtime_missing_then_new_then_wait():
    sync = ObservationSync(max_age_ns=S // 2)
    r = sync.take(now_ns=10 * S)
    assert r.kind == "missing" and "agentview, wrist, joint_states" in r.detail
    sync.put("agentview", 10 * S, "a")
    sync.put("joint_states", 10 * S, "j")
    r = sync.take(10 * S)
    assert r.kind == "missing" and r.detail.endswith("wrist")
    sync.put("wrist", 10 * S + 5, "w")
    r = sync.take(10 * S + 10)
    assert r.kind == "new" and r.stamp_ns == 10 * S  # the oldest part stamps the observation
    assert r.values == {"agentview": "a", "wrist": "w", "joint_states": "j"}
    assert sync.take(10 * S + 20).kind == "wait"  # never answer the same observation twice
    _put_all(sync, 10 * S + S // 20)
    assert sync.take(10 * S + S // 20).kind == "new"


def test_realtime_stale_input_named_and_no_observation():
    sync = ObservationSync(max_age_ns=S // 2)
    _put_all(sync, 10 * S)
    sync.put("agentview", 11 * S, "a")
    sync.put("joint_states", 11 * S, "j")
    r = sync.take(11 * S)
    assert r.kind == "stale" and "wrist is 1.00 s old" in r.detail and "agentview" not in r.detail
    r = sync.take(20 * S)
    assert r.kind == "stale" and all(n in r.detail for n in ("agentview", "wrist", "joint_states"))


def test_realtime_future_stamp_is_reported():
    sync = ObservationSync(max_age_ns=S // 2)
    _put_all(sync, 20 * S)
    r = sync.take(10 * S)
    assert r.kind == "stale" and "in the future" in r.detail


def test_realtime_one_early_stamp_never_blocks_the_valid_ones():
    """One observation stamped 0.45 s ahead (within max_age) used to be answered and, as the watermark,
    silently hold back the next 8 valid observations at 20 Hz."""
    sync = ObservationSync(max_age_ns=S // 2)
    now = 100 * S
    _put_all(sync, now + 45 * S // 100)
    r = sync.take(now)
    assert r.kind == "stale" and "0.450 s in the future" in r.detail
    answered = 0
    for k in range(1, 9):  # the next 8 valid observations, 50 ms apart
        t = now + k * S // 20
        _put_all(sync, t)
        r = sync.take(t + 1000)
        answered += r.kind == "new"
    assert answered == 8
    _put_all(sync, 200 * S + 10 * 10**6)  # 10 ms early: within the tolerance, answered
    assert sync.take(200 * S).kind == "new"


@pytest.mark.parametrize("lockstep", [False, True])
def test_an_input_whose_messages_are_all_dropped_says_why(lockstep):
    """Issue 20: a crop_box larger than the camera frame dropped every frame while the diagnostics said
    "no message yet"; now "missing" says the input's messages are dropped and why, until a valid one."""
    why = "camera/agentview/image_raw: crop_box [0, 0, 640, 480] does not fit in a 64x64 (WxH) frame"
    sync = ObservationSync(max_age_ns=S // 2, lockstep=lockstep)
    for k in range(3):
        sync.dropped("agentview", why)
        sync.put("wrist", 10 * S + k, "w")
        sync.put("joint_states", 10 * S + k, "j")
    r = sync.take(10 * S + 3)
    assert r.kind == "missing", r
    assert r.detail == f"every agentview message dropped (3 since its last valid one): {why}"
    if not lockstep:
        _put_all(sync, 11 * S)
        assert sync.take(11 * S).kind == "new"
        sync.dropped("agentview", why)
        sync.put("wrist", 12 * S, "w")
        sync.put("joint_states", 12 * S, "j")
        r = sync.take(12 * S)
        assert r.kind == "stale" and r.detail.startswith(f"agentview is 1.00 s old (every agentview message dropped (1 "
                                                         f"since its last valid one): {why})"), r.detail
    _put_all(sync, 13 * S)  # a valid one: the drops are forgotten
    assert sync.take(13 * S).kind == "new"
    sync.reset()
    assert sync.take(14 * S).detail.startswith("no message yet on agentview") or lockstep
    with pytest.raises(KeyError):
        sync.dropped("action", why)


def test_lockstep_says_why_an_old_sample_is_dropped():
    sync = ObservationSync(max_age_ns=S, lockstep=True)
    _put_all(sync, 500)
    assert sync.take(0).kind == "new"
    assert sync.put("agentview", 400, "late").startswith("agentview stamped")
    assert "older than the last answered" in sync.put("wrist", 400, "late")
    assert sync.put("joint_states", 500, "re-sent") is None  # a repeat is not a drop
    assert sync.dropped_old == 2


def test_lockstep_pairs_identical_stamps_once_and_repeats():
    sync = ObservationSync(max_age_ns=S, lockstep=True)
    sync.put("agentview", 100, "a100")
    sync.put("wrist", 100, "w100")
    assert sync.take(0).kind == "wait"
    sync.put("joint_states", 99, "j99")  # a mismatched stamp never completes an observation
    assert sync.take(0).kind == "wait"
    sync.put("joint_states", 100, "j100")
    r = sync.take(10**15)  # age is irrelevant in lockstep
    assert r.kind == "new" and r.stamp_ns == 100 and r.values["joint_states"] == "j100"
    assert sync.take(0).kind == "wait"
    sync.put("agentview", 100, "again")
    sync.put("wrist", 100, "again")
    assert sync.take(0).kind == "wait"  # only part of it came again
    sync.put("joint_states", 100, "again")  # the bridge re-sent the whole answered observation
    r = sync.take(0)
    assert r.kind == "repeat" and r.stamp_ns == 100
    assert sync.take(0).kind == "wait"
    _put_all(sync, 200)
    assert sync.take(0).stamp_ns == 200


def test_lockstep_reset_keeps_watermark():
    sync = ObservationSync(max_age_ns=S, lockstep=True)
    _put_all(sync, 500)
    assert sync.take(0).kind == "new"
    sync.reset()
    _put_all(sync, 400)  # a late message of the previous episode
    assert sync.take(0).kind == "wait"
    _put_all(sync, 600)
    assert sync.take(0).kind == "new"


def test_unknown_input_and_bad_bound():
    with pytest.raises(ValueError):
        ObservationSync(max_age_ns=0)
    with pytest.raises(KeyError, match="unknown observation input 'depth'"):
        ObservationSync(max_age_ns=1).put("depth", 0, None)


def test_stats():
    st = RollingStats(window=3)
    for v in (1, 2, 3, 4):
        st.add(v)
    assert st.percentile(50) == 3 and len(st) == 3
    m = RateMeter(window_s=1.0)
    for i in range(21):
        m.tick(i * S // 20)
    assert m.rate_hz(S) == pytest.approx(20.0)

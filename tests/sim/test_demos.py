"""Demo generation: scheduling / resume logic offline, one real 64 px demo bag end to end."""
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.sim import demos
from robossm_ros.sim.demos import AttemptResult, GenerateConfig
from robossm_ros.sim.render_detail import RENDER_REVISION

TASK = "pick_up_the_butter_and_place_it_in_the_basket"
OTHER = "pick_up_the_milk_and_place_it_in_the_basket"


def test_paths_and_seeds_are_deterministic(tmp_path):
    assert demos.demo_path(tmp_path, "s", "t", 7) == tmp_path / "s" / "t" / "demo_007"
    a = demos.attempt_rng(0, TASK, 3).random(4)
    np.testing.assert_array_equal(a, demos.attempt_rng(0, TASK, 3).random(4))
    assert not np.allclose(a, demos.attempt_rng(0, TASK, 4).random(4))
    assert not np.allclose(a, demos.attempt_rng(1, TASK, 3).random(4))
    assert not np.allclose(a, demos.attempt_rng(0, OTHER, 3).random(4))


def test_config_validation(tmp_path):
    with pytest.raises(KeyError, match="known suites"):
        GenerateConfig(suite="nope", out=tmp_path)
    with pytest.raises(ValueError, match="not in suite"):
        GenerateConfig(suite="libero_object", out=tmp_path, tasks=["KITCHEN_SCENE1_x"])
    with pytest.raises(ValueError, match="per_task"):
        GenerateConfig(suite="libero_object", out=tmp_path, per_task=0)
    with pytest.raises(ValueError, match="init states"):
        GenerateConfig(suite="libero_object", out=tmp_path, per_task=51)
    with pytest.raises(ValueError, match="workers"):
        GenerateConfig(suite="libero_object", out=tmp_path, workers=0)
    cfg = GenerateConfig(suite="libero_object", out=str(tmp_path), split="test")
    assert cfg.tasks == ["pick_up_the_cream_cheese_and_place_it_in_the_basket",
                         "pick_up_the_tomato_sauce_and_place_it_in_the_basket"]
    assert isinstance(cfg.out, Path)


def _fake_attempt(fail):
    """A stand-in for the simulator job: fails on the given (task, init) pairs, else 'writes'."""
    calls = []

    def run(suite, task, init, seed, image_size=64, out=None, writer=None, cameras=True, **settings):
        calls.append((task, init))
        if (task, init) in fail:
            return AttemptResult(task, init, False, 280)
        path = demos.demo_path(out, suite, task, init)
        writer(path, None)
        return AttemptResult(task, init, True, 100 + init, written=path)

    return run, calls


def _fake_writer(path, episode):
    path.mkdir(parents=True)
    (path / "metadata.yaml").write_text("fake\n")


def test_generate_skips_failed_inits_and_resumes(tmp_path, monkeypatch):
    run, calls = _fake_attempt(fail={(TASK, 1), (TASK, 2), (OTHER, 0)})
    monkeypatch.setattr(demos, "run_attempt", run)
    cfg = GenerateConfig(suite="libero_object", out=tmp_path, tasks=[TASK, OTHER], per_task=3)
    stats = demos.generate(cfg, writer=_fake_writer, progress=False)
    assert calls == [(TASK, 0), (TASK, 1), (TASK, 2), (TASK, 3), (TASK, 4),
                     (OTHER, 0), (OTHER, 1), (OTHER, 2), (OTHER, 3)]
    assert demos.existing_demos(tmp_path, "libero_object", TASK) == {0, 3, 4}
    assert [(s.attempts, s.successes, s.written, s.failed_inits) for s in stats] == [
        (5, 3, 3, [1, 2]), (4, 3, 3, [0])]
    assert stats[0].mean_length == pytest.approx((100 + 103 + 104) / 3)
    table = demos.format_generate_table(stats)
    assert TASK in table and "[1, 2]" in table

    assert demos.load_failures(tmp_path, "libero_object", TASK, 0) == {1, 2}
    assert demos.load_failures(tmp_path, "libero_object", TASK, 1) == set()  # other seed
    # resume: complete bags are kept, known failures skipped, only missing demos attempted
    calls.clear()
    cfg.per_task = 4
    stats = demos.generate(cfg, writer=_fake_writer, progress=False)
    assert calls == [(TASK, 5), (OTHER, 4)]
    assert [s.existing for s in stats] == [3, 3]
    # a half-written (hidden temporary) bag does not count as a demo
    (tmp_path / "libero_object" / TASK / ".demo_009.tmp-x").mkdir()
    assert demos.existing_demos(tmp_path, "libero_object", TASK) == {0, 3, 4, 5}


def test_a_run_removes_what_a_killed_run_left_behind(tmp_path, monkeypatch, capsys):
    """A killed `demos generate` left hidden .demo_*.tmp-* directories that no run removed (issue 12)."""
    import os
    import time

    run, _ = _fake_attempt(fail=set())
    monkeypatch.setattr(demos, "run_attempt", run)
    d = tmp_path / "libero_object" / TASK
    stale = d / ".demo_004.tmp-k1ll3d"
    (stale / "demo_004").mkdir(parents=True)
    (stale / "demo_004" / "demo_004_0.mcap").write_bytes(b"half a bag")
    stale_failures = d / ".expert_failures.json.tmp-12345"
    stale_failures.write_text("{")
    old = time.time() - 3600
    for p in (stale / "demo_004" / "demo_004_0.mcap", stale / "demo_004", stale, stale_failures):
        os.utime(p, (old, old))
    fresh = d / ".demo_005.tmp-running"  # a concurrent run's bag being written now: kept
    fresh.mkdir()
    cfg = GenerateConfig(suite="libero_object", out=tmp_path, tasks=[TASK], per_task=1)
    demos.generate(cfg, writer=_fake_writer, progress=False)
    assert not stale.exists() and not stale_failures.exists() and fresh.exists()
    assert "removed 2 stale temporary file(s)" in capsys.readouterr().out
    assert demos.existing_demos(tmp_path, "libero_object", TASK) == {0}


def test_generate_stops_when_init_states_run_out(tmp_path, monkeypatch):
    run, calls = _fake_attempt(fail={(TASK, i) for i in range(50)})
    monkeypatch.setattr(demos, "run_attempt", run)
    cfg = GenerateConfig(suite="libero_object", out=tmp_path, tasks=[TASK], per_task=2,
                         max_init_states=5)
    (s,) = demos.generate(cfg, writer=_fake_writer, progress=False)
    assert (s.attempts, s.written, s.failed_inits) == (5, 0, [0, 1, 2, 3, 4])


def test_sampled_scenes_leave_the_libero_init_states_alone(tmp_path, monkeypatch):
    run, calls = _fake_attempt(fail={(TASK, 1001)})
    monkeypatch.setattr(demos, "run_attempt", run)
    with pytest.raises(ValueError, match="scenes"):
        GenerateConfig(suite="libero_object", out=tmp_path, scenes="random")
    # more demos than LIBERO's 50 init states is fine when the scenes are sampled
    assert GenerateConfig(suite="libero_object", out=tmp_path, per_task=60, scenes="sampled")
    cfg = GenerateConfig(suite="libero_object", out=tmp_path, tasks=[TASK], per_task=3,
                         scenes="sampled")
    (s,) = demos.generate(cfg, writer=_fake_writer, progress=False)
    assert calls == [(TASK, 1000), (TASK, 1001), (TASK, 1002), (TASK, 1003)]
    assert demos.existing_demos(tmp_path, "libero_object", TASK) == {1000, 1002, 1003}
    assert s.failed_inits == [1001]
    assert demos.demo_path(tmp_path, "libero_object", TASK, 1002).name == "demo_1002"


@pytest.mark.sim
def test_generate_one_real_demo_bag(tmp_path):
    from robossm_ros.data.bag_read import read_episode

    cfg = GenerateConfig(suite="libero_object", out=tmp_path, tasks=[TASK], per_task=1,
                         image_size=64)
    (s,) = demos.generate(cfg, progress=False)
    assert (s.attempts, s.successes, s.written) == (1, 1, 1)
    path = demos.demo_path(tmp_path, "libero_object", TASK, 0)
    ep = read_episode(path)
    assert ep.info.suite == "libero_object" and ep.info.task == TASK
    assert ep.info.init_state_index == 0 and ep.info.success
    assert ep.info.language == "pick up the butter and place it in the basket"
    T = len(ep)
    assert T == s.lengths[0]
    assert ep.agentview.shape == (T, 64, 64, 3) and ep.wrist.shape == (T, 64, 64, 3)
    np.testing.assert_array_equal(ep.stamps_ns, np.arange(T) * 50_000_000)
    assert np.all(np.abs(ep.actions) <= 1) and ep.actions[0, 6] == -1.0
    # the robot moves during the demo and the gripper closes on the butter at some point
    assert np.ptp(ep.joint_pos, axis=0).max() > 0.3
    assert ep.gripper[:, 0].min() < 0.03 < ep.gripper[0, 0] + 1e-3

    # the saved actions replay to success from the same init state (what a bag promises)
    from robossm_ros.sim.libero_env import LiberoEnv

    with LiberoEnv("libero_object", TASK, cameras=False) as env:
        env.reset(0)
        results = [env.step(a)[2] for a in ep.actions]
    assert results[-1] and not any(results[:-1])

    # rerun: nothing to do
    (s,) = demos.generate(cfg, progress=False)
    assert (s.existing, s.attempts) == (1, 0)


def test_cli_lists_suites_and_rejects_bad_arguments(capsys, tmp_path):
    from robossm_ros.cli import main

    assert main(["demos", "suites", "--suite", "libero_object"]) == 0
    out = capsys.readouterr().out
    assert "libero_object: LIBERO libero_object, max 280 steps" in out
    assert out.count("  train  ") == 8 and out.count("  test   ") == 2 and "why:" in out
    assert main(["demos", "generate", "--suite", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown suite 'nope'" in capsys.readouterr().err
    assert main(["demos", "rates", "--suite", "libero_object", "--tasks", "fly"]) == 2
    assert "not in suite" in capsys.readouterr().err
    assert main(["demos", "generate", "--suite", "libero_object", "--per-task", "0",
                 "--out", str(tmp_path)]) == 2


def test_a_demo_written_meanwhile_by_another_run_is_kept(tmp_path, monkeypatch):
    """Two runs on one directory (e.g. a stopped run's orphaned worker): the loser keeps the bag."""
    from robossm_ros.sim import experts

    class Rollout:
        success, steps, actions, noise_sigma = True, 3, np.zeros((3, 7)), 0.0
        applied = actions

    env = type("E", (), {"cameras": False, "set_rendering": lambda self, on: None})()
    monkeypatch.setattr(demos, "_env_for", lambda *a: env)
    monkeypatch.setattr(experts, "expert_for", lambda env: None)
    monkeypatch.setattr(experts, "run_expert", lambda *a, **settings: Rollout())
    monkeypatch.setattr(demos, "record_replay", lambda *a, **settings: "episode")

    def lost_the_race(path, episode):
        raise FileExistsError(f"{path}: a bag already exists there")

    r = demos.run_attempt("libero_object", TASK, 1000, 0, out=str(tmp_path), writer=lost_the_race, cameras=False)
    assert r.success and r.written == demos.demo_path(tmp_path, "libero_object", TASK, 1000)
    assert "kept the existing bag" in r.note


def test_pool_workers_end_with_their_parent(tmp_path):
    """A killed generate/eval run leaves no orphaned simulator worker behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = ("import os, sys, time\n"
            "from concurrent.futures import ProcessPoolExecutor\n"
            "from multiprocessing import get_context\n"
            "from robossm_ros.workers import die_with_parent\n"
            "pool = ProcessPoolExecutor(1, mp_context=get_context('spawn'), initializer=die_with_parent,\n"
            "                           initargs=(os.getpid(),))\n"
            "print(pool.submit(os.getpid).result(), flush=True)\n"
            "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        # a zombie (exited, not yet reaped by init) also counts as gone
        with open(f"/proc/{worker}/stat") as f:
            if f.read().split(")")[-1].split()[0] == "Z":
                break
        time.sleep(0.2)
    else:
        os.kill(worker, signal.SIGKILL)
        raise AssertionError("the worker outlived its killed parent")


def test_noisy_demo_records_the_clean_expert_action(tmp_path):
    """DART: the simulator executes expert + noise, the bag records the expert's clean action and how
    much noise was drawn; replaying the executed actions repeats the attempt; the noise leaves the
    gripper command and the expert's own random draws alone."""
    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.sim.action_noise import ActionNoise
    from robossm_ros.sim.experts import expert_for, run_expert
    from robossm_ros.sim.libero_env import LiberoEnv

    noise = ActionNoise(0.3, "constant")
    with LiberoEnv("libero_object", TASK, cameras=False) as env:
        rollout = run_expert(env, expert_for(env), 0, demos.attempt_rng(0, TASK, 0), noise=noise,
                             noise_rng=demos.attempt_rng(0, TASK, 0, stream="action_noise"), hold_jitter=6)
        assert rollout.success and rollout.noise_sigma == 0.3
        diff = rollout.executed - rollout.actions
        assert np.all(diff[:, 6] == 0) and 0.15 < np.std(diff[:, :6][np.abs(rollout.executed[:, :6]) < 1]) < 0.45
        # replaying what was executed repeats the attempt; the clean labels alone would not be the same run
        env.reset(0)
        replay = [env.step(a)[2] for a in rollout.executed]
        assert replay[-1] and not any(replay[:-1])

    with pytest.raises(ValueError, match=r"sigma must be in \[0, 1\]"):
        GenerateConfig(suite="libero_object", out=tmp_path, action_noise=1.5)
    with pytest.raises(ValueError, match="noise_schedule"):
        GenerateConfig(suite="libero_object", out=tmp_path, action_noise=0.2, noise_schedule="ramp")
    with pytest.raises(ValueError, match="hold_jitter"):
        GenerateConfig(suite="libero_object", out=tmp_path, hold_jitter=-1)
    cfg = GenerateConfig(suite="libero_object", out=tmp_path, tasks=[TASK], per_task=1, action_noise=0.3,
                         hold_jitter=6)
    assert cfg.attempts_key() == "0|noise=0.3/constant|hold=6" and GenerateConfig(
        suite="libero_object", out=tmp_path).attempts_key() == "0"
    (s,) = demos.generate(cfg, progress=False)
    assert s.written == 1
    ep = read_episode(demos.demo_path(tmp_path, "libero_object", TASK, 0))
    np.testing.assert_array_equal(ep.actions, rollout.actions)  # the labels: the clean expert actions
    assert ep.info.generation == {"expert_seed": 0, "action_noise_sigma": 0.3, "action_noise_max": 0.3,
                                  "noise_schedule": "constant", "noise_dims": 6, "hold_jitter": 6,
                                  "render_revision": RENDER_REVISION["fast"]}
    assert ep.info.render_detail == "fast"

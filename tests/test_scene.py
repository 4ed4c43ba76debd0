"""Scene transfer matrices: executors, the disk cache, and what a rig puts in them."""

import dataclasses
import pickle
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml

from anc_audio import rig
from anc_audio.acoustics import scene
from anc_audio.acoustics.sources import incident
from anc_audio.geometry import Body

F = np.array([50.0, 100.0, 150.0])


class PicklingExecutor(Executor):
    """Runs each job on a pickled copy of its call, as a remote (dask) worker would."""

    def __init__(self):
        self.calls = 0

    def submit(self, fn, *args, **kwargs):
        fn, args, kwargs = pickle.loads(pickle.dumps((fn, args, kwargs)))
        self.calls += 1
        fut = Future()
        fut.set_result(fn(*args, **kwargs))
        return fut


def test_any_executor_gives_the_serial_result(sphere_spec):
    serial = scene.compute(sphere_spec, F)
    with ThreadPoolExecutor(2) as pool:
        threaded = scene.compute(sphere_spec, F, executor=pool)
    remote = PicklingExecutor()
    pickled = scene.compute(sphere_spec, F, executor=remote)
    assert remote.calls == len(F)
    for tr in (threaded, pickled):
        assert np.array_equal(tr.present, serial.present) and np.array_equal(tr.removed, serial.removed)
    assert np.array_equal(serial.frequencies, F)


def test_removed_is_the_free_field_and_present_adds_the_scattering(sphere_spec):
    tr = scene.compute(sphere_spec, F)
    k = 2 * np.pi * F[1] / sphere_spec.speed_of_sound
    assert np.allclose(tr.removed[1], incident(sphere_spec.receivers, sphere_spec.sources, k))
    assert np.all(np.abs(tr.scattered) > 0)


def test_cache_is_reused_and_invalidated_by_any_change(sphere_spec, tmp_path, monkeypatch):
    first = scene.load_or_compute(sphere_spec, F, tmp_path, "s")
    assert not first.from_cache
    calls = []
    real = scene.compute
    monkeypatch.setattr(scene, "compute", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = scene.load_or_compute(sphere_spec, F, tmp_path, "s")
    assert again.from_cache and not calls and np.array_equal(again.present, first.present)
    changes = [
        dataclasses.replace(sphere_spec, body=Body("sphere", (1.02, 1.02, 1.02))),
        dataclasses.replace(sphere_spec, body=Body("sphere", (1.0, 1.0, 1.0), center=(0.0, 0.0, 0.01))),
        dataclasses.replace(sphere_spec, speed_of_sound=344.0),
        dataclasses.replace(sphere_spec, receivers=((0.0, 0.0, 1.5),) + sphere_spec.receivers[1:]),
        dataclasses.replace(sphere_spec, sources=sphere_spec.sources[:2]),
        dataclasses.replace(sphere_spec, elements_per_wavelength=9.0),
    ]
    for spec in changes:
        assert not scene.load_or_compute(spec, F, tmp_path, "s").from_cache
    assert not scene.load_or_compute(sphere_spec, F[:2], tmp_path, "s").from_cache
    assert len(calls) == len(changes) + 1
    assert len(list(tmp_path.glob("*.npz"))) == len(changes) + 2
    assert not list(tmp_path.glob("*.tmp*"))


def test_a_key_does_not_follow_the_last_bits_of_a_derived_position(sphere_spec):
    """Positions and angles made through a libm's trigonometry differ in their last bits from one CPU to another;
    the key rounds every float to 9 decimals (paper-lab's shipped scenes were keyed on another core), and still
    follows a micrometre."""
    src = sphere_spec.sources[0]

    def moved(dx):
        p = np.asarray(src.position, float)
        return dataclasses.replace(sphere_spec, sources=(dataclasses.replace(src, position=tuple(p + dx)),)
                                   + tuple(sphere_spec.sources[1:]))

    ulp = np.spacing(np.abs(np.asarray(src.position, float)) + 1.0)
    assert moved(ulp).key(F) == sphere_spec.key(F)
    assert moved(np.array([1e-6, 0.0, 0.0])).key(F) != sphere_spec.key(F)
    assert dataclasses.replace(sphere_spec, speed_of_sound=343.0 + 1e-13).key(F) == \
        dataclasses.replace(sphere_spec, speed_of_sound=343.0).key(F)


def test_a_corrupt_cache_file_is_recomputed(sphere_spec, tmp_path):
    tr = scene.load_or_compute(sphere_spec, F, tmp_path, "s")
    with open(tr.cache_path, "wb") as fh:
        fh.write(b"not a cache")
    again = scene.load_or_compute(sphere_spec, F, tmp_path, "s")
    assert not again.from_cache and np.array_equal(again.present, tr.present)


@pytest.fixture
def sphere_rig(tmp_path):
    data = yaml.safe_load(open(Path(__file__).resolve().parent.parent / "rigs" / "paper-config3.yaml"))
    data["scene"]["body"] = {"shape": "sphere", "radius": 0.4}
    path = tmp_path / "sphere.yaml"
    path.write_text(yaml.safe_dump(data))
    return rig.load(path)


def test_a_rig_primary_gives_its_level_at_the_body_centre(sphere_rig):
    spec = scene.spec_from_rig(sphere_rig)
    assert spec.solver == "series"
    assert len(spec.sources) == 15 and len(spec.receivers) == 34
    k = 2 * np.pi * 280.0 / spec.speed_of_sound
    free = incident([sphere_rig.scene.body.center], spec.sources, k)[0]
    assert abs(free[-1]) == pytest.approx(1.0)  # level_pa
    assert np.allclose(np.abs(free[:-1]) * 4 * np.pi * np.linalg.norm(sphere_rig.scene.actuators, axis=1), 1.204)


def test_frequency_grid_reaches_past_the_band_for_the_taper():
    f = scene.frequency_grid((40.0, 600.0), 10.0)
    assert f[0] == 10.0 and f[-1] == 750.0 and np.allclose(np.diff(f), 10.0)


def test_mesh_is_finer_near_transducers_close_to_the_body():
    spec = scene.SceneSpec(Body("box", (1.56, 0.94, 0.5)), "bem", (), ((2.0, 0.0, 0.0),), 343.2, 7.0)
    h_far = scene.mesh_size(spec, 250.0, [[2.0, 0.0, 0.0]])
    assert h_far == pytest.approx(343.2 / 250.0 / 7.0)
    assert scene.mesh_size(spec, 50.0, [[0.88, 0.0, 0.0]]) == pytest.approx(0.1)
    # never more elements than the bound, however close a transducer
    h = scene.mesh_size(spec, 250.0, [[0.781, 0.0, 0.0]])
    from anc_audio.acoustics import bem

    assert len(bem.box_mesh(spec.body.size, h)[1]) <= 1.2 * scene.MAX_ELEMENTS
    assert len(bem.box_mesh(spec.body.size, h * 0.8)[1]) > scene.MAX_ELEMENTS


def test_a_dask_distributed_executor_works_unchanged(sphere_spec):
    distributed = pytest.importorskip("distributed")
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None) as client:
        tr = scene.compute(sphere_spec, F, executor=client.get_executor())
    assert np.array_equal(tr.present, scene.compute(sphere_spec, F).present)


def test_scene_and_study_run_on_a_dask_cluster_given_its_scheduler(sphere_rig, tmp_path, capsys):
    """`--scheduler ADDRESS`: the scene's frequencies and the study's cases go to the cluster's workers."""
    import json

    from anc_audio.cli import main

    distributed = pytest.importorskip("distributed")
    rig_file = str(sphere_rig.path)
    with distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=2,
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert main(["scene", rig_file, "--cache", str(tmp_path / "c"), "--scheduler", address, "--json",
                     str(tmp_path / "scene.json")]) == 0
        assert main(["study", rig_file, "--scheduler", address, "--out", str(tmp_path), "--json",
                     str(tmp_path / "study.json")]) == 0
    s = json.loads((tmp_path / "scene.json").read_text())
    assert s["from_cache"] is False
    tr = scene.cached(scene.spec_from_rig(sphere_rig), scene.frequency_grid(sphere_rig.scene.band_hz,
                                                                          sphere_rig.scene.frequency_step_hz),
                      tmp_path / "c", sphere_rig.name)
    here = scene.transfer_at(scene.spec_from_rig(sphere_rig), float(tr.frequencies[5]))[0]
    assert np.allclose(tr.present[5], here)
    assert main(["study", rig_file, "--workers", "1", "--out", str(tmp_path), "--json",
                 str(tmp_path / "local.json")]) == 0
    there, local = (json.loads((tmp_path / f).read_text()) for f in ("study.json", "local.json"))
    assert there["reduction_db"] == local["reduction_db"] and there["estimation_error"] == local["estimation_error"]


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:9", "foo"])
def test_a_scheduler_that_does_not_answer_is_one_line(sphere_rig, tmp_path, capsys, address):
    from anc_audio.cli import main

    pytest.importorskip("distributed")
    with pytest.raises(SystemExit) as exit_:
        main(["scene", str(sphere_rig.path), "--cache", str(tmp_path), "--scheduler", address])
    assert exit_.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"anc-audio: error: --scheduler {address}: no dask scheduler "
                                               "answers there")



def _first_job_quick_then_held(args):
    """A scene job in a forked worker: the costliest (first) returns at once, every other one waits until the
    test's release file appears (an hour at most)."""
    import os
    import time

    spec, freqs = args
    if max(freqs) < 600.0:
        for _ in range(36000):
            if Path(os.environ["ANC_AUDIO_TEST_RELEASE"]).exists():
                break
            time.sleep(0.1)
    return [(np.zeros((1, 1)), np.zeros((1, 1)), 0) for _ in freqs]


def _default_signals():
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def test_ctrl_c_in_a_scene_stops_its_pool_at_once(tmp_path, monkeypatch):
    """Ctrl+C while a scene's pool holds jobs: the pool's workers are terminated in their jobs and the queued
    jobs cancelled (an executor's shutdown alone waited for every job handed out: minutes of BEM), and the
    KeyboardInterrupt reaches the caller, nothing returned."""
    import multiprocessing
    import threading
    from concurrent.futures import ProcessPoolExecutor

    from anc_audio.acoustics.sources import Source

    box = scene.SceneSpec(Body("box", (0.4, 0.3, 0.2)), "bem", (Source("point", (1.0, 0.2, 0.1), 1.204),),
                          ((0.6, 0.0, 0.0), (0.0, 0.5, 0.1)), 343.0)
    monkeypatch.setenv("ANC_AUDIO_TEST_RELEASE", str(tmp_path / "release"))  # the held jobs' way out
    workers = []

    class Pool(ProcessPoolExecutor):
        def shutdown(self, *args, **kwargs):
            workers.extend((self._processes or {}).values())
            super().shutdown(*args, **kwargs)

    # forked from this process, the workers would inherit a signal handler another test left in it; a scene's
    # own come from a fork server, with Python's defaults: so do these
    monkeypatch.setattr(scene, "process_pool", lambda: Pool(2, mp_context=multiprocessing.get_context("fork"),
                                                            initializer=_default_signals))
    monkeypatch.setattr(scene, "_transfers_job", _first_job_quick_then_held)
    freqs = np.array([120.0, 200.0, 300.0, 400.0, 600.0])  # five meshes: five jobs, two held in the workers
    assert len(scene.plan(box, freqs)) == 5

    def ctrl_c(done, total):
        raise KeyboardInterrupt

    caught = []

    def call():
        try:
            scene.compute(box, freqs, progress=ctrl_c)
        except BaseException as exc:
            caught.append(exc)

    try:
        t = threading.Thread(target=call, daemon=True)
        t.start()
        t.join(120)  # the held jobs wait an hour: only a stopped pool lets compute end within this
        assert not t.is_alive(), "compute waited for its pool's jobs after Ctrl+C"
        assert len(caught) == 1 and type(caught[0]) is KeyboardInterrupt
        for w in workers:  # (a worker still starting when the pool was stopped ends a moment later)
            w.join(10)
        assert len(workers) == 2 and not any(w.is_alive() for w in workers)
    finally:
        (tmp_path / "release").touch()


def _descendants(pid):
    """The processes below `pid` (read from /proc), with their depth under it."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, level = {}, {pid}
    for depth in range(1, 5):
        level = {p for p, pp in parents.items() if pp in level}
        found.update((p, depth) for p in level)
    return found


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the processes from /proc")
@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
@pytest.mark.parametrize("command", [["scene"], ["study", "--frequency", "200", "300", "--workers", "2"]],
                         ids=["scene", "study"])
def test_a_signal_stops_a_pool_and_every_process_it_started(tmp_path, command, signame, code):
    """`anc-audio scene` (its jobs) and `anc-audio study` (its cases) stopped while their pool's workers compute
    BEMs: Ctrl+C (SIGINT to the terminal's process group) and SIGTERM (to the command alone, as `kill`, `timeout`
    or a scheduler send it) both end it in moments with 128 + the signal and one line, write nothing, and leave no
    process of its running (SIGTERM had killed the command alone: its workers computed on for minutes), nor a
    warning of leaked semaphores."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import SPHERE_RIG

    d = dict(SPHERE_RIG, name="box-test")
    d["scene"] = dict(d["scene"], body={"shape": "box", "size": [0.5, 0.4, 0.3]}, solver="bem")
    path = tmp_path / "box-test.yaml"
    path.write_text(yaml.safe_dump(d))
    proc = subprocess.Popen([sys.executable, "-m", "anc_audio", command[0], str(path), *command[1:]], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        started = {}
        for _ in range(600):  # the fork server's workers (depth 2) in their jobs
            started = _descendants(proc.pid)
            if sum(depth == 2 for depth in started.values()) >= 2 or proc.poll() is not None:
                break
            time.sleep(0.1)
        assert sum(depth == 2 for depth in started.values()) >= 2, (started, proc.poll())
        time.sleep(1.0)
        t0 = time.monotonic()
        if signame == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        ended = time.monotonic() - t0
        for _ in range(100):
            if not any(_alive(p) for p in started):
                break
            time.sleep(0.1)
        assert proc.returncode == code, err
        assert ended < 10.0
        assert not [p for p in started if _alive(p)], started
        assert err.strip().splitlines()[-1:] == [f"Interrupted by user{' (SIGTERM)' * (signame == 'SIGTERM')}"], err
        assert "Traceback" not in err and "leaked" not in err, err
        assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["box-test.yaml"]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.slow
def test_scenes_along_share_the_solves_and_equal_each_computed_alone(tmp_path):
    """A drifting lab's knocked mics: computed in the same BEM solves as the rig's own receivers, each part
    equals its scene computed alone (the knocked one's mesh sized by the receivers where they stood) and is
    cached under its own key; a scene that differs in more than its receivers is refused."""
    from anc_audio.acoustics.sources import Source

    spec = scene.SceneSpec(Body("box", (0.5, 0.3, 0.3)), "bem", (Source("point", (1.0, 0.3, 0.0), 1.2),),
                           ((0.4, 0.05, 0.0), (-0.2, 0.5, 0.1), (0.0, 0.0, 0.8)), 343.0)
    knocked = dataclasses.replace(spec, receivers=tuple(tuple(np.add(p, 0.003)) for p in spec.receivers),
                                  mesh_receivers=spec.receivers)
    freqs = np.array([150.0, 300.0])
    tr = scene.load_or_compute(spec, freqs, tmp_path, "lab", executor=ThreadPoolExecutor(1), along=[knocked])
    alone = scene.compute(spec, freqs, executor=ThreadPoolExecutor(1))
    np.testing.assert_allclose(tr.present, alone.present, rtol=1e-12)
    np.testing.assert_allclose(tr.removed, alone.removed, rtol=1e-12)
    cached = scene.cached(knocked, freqs, tmp_path, "lab")
    knocked_alone = scene.compute(knocked, freqs, executor=ThreadPoolExecutor(1))
    assert cached is not None and cached.present.shape == tr.present.shape
    np.testing.assert_allclose(cached.present, knocked_alone.present, rtol=1e-12)
    assert np.abs(cached.present - tr.present).max() > 1e-4 * np.abs(tr.present).max()  # the knock is heard
    assert scene.cached(spec, freqs, tmp_path, "lab") is not None
    other = dataclasses.replace(knocked, speed_of_sound=340.0)
    with pytest.raises(ValueError, match="differs in more than its receivers"):
        scene.load_or_compute(dataclasses.replace(spec, speed_of_sound=345.0), freqs, tmp_path, "lab2",
                              along=[other])

"""register(): equality with the CLI, the maps, the report, saving, landmarks, the plan,
the GIL released, Ctrl-C."""

import _thread
import json
import signal
import threading
import time

import numpy as np
import pytest

import stablescore as ss
from conftest import REPO


def read_surface_points(path):
    rows = [l.split() for l in path.read_text().splitlines() if l and not l.startswith("#")]
    return np.array([int(r[0]) for r in rows]), np.array([[float(x) for x in r[1:]] for r in rows])


def read_obj_vertices(path):
    return np.array(
        [[float(x) for x in l.split()[1:4]] for l in path.read_text().splitlines() if l.startswith("v ")]
    )


@pytest.mark.parametrize(
    "flags, kw",
    [
        (["--guidance", "none", "--iters", "60"], dict(guidance="none", iters=60)),
        # The shipped plan with the 2D model built in (two views to keep it short).
        (["--iters", "40", "--views", "0:0,90:0"], dict(iters=40, views="0:0,90:0")),
    ],
    ids=["geometry", "flow"],
)
def test_python_and_cli_agree(pair_files, tmp_path, cli, flags, kw):
    src, tgt = pair_files / "source.obj", pair_files / "target.obj"
    done = cli("register", src, tgt, "--out", tmp_path / "cli", "--quiet", *flags)
    assert done.returncode == 0, done.stderr
    reg = ss.register(str(src), str(tgt), progress=False, **kw)
    reg.save(tmp_path / "py")
    for name in ["correspondence.txt", "target_to_source.txt"]:
        cf, cb = read_surface_points(tmp_path / "cli" / name)
        pf, pb = read_surface_points(tmp_path / "py" / name)
        np.testing.assert_array_equal(pf, cf, err_msg=name)
        np.testing.assert_allclose(pb, cb, rtol=0, atol=1e-9, err_msg=name)
    # In memory, the same maps as the files (which print 12 digits or more).
    faces, bary = reg.correspondence
    cf, cb = read_surface_points(tmp_path / "cli" / "correspondence.txt")
    np.testing.assert_array_equal(faces, cf)
    np.testing.assert_allclose(bary, cb, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        reg.registered_vertices, read_obj_vertices(tmp_path / "cli" / "registered.obj"), rtol=0, atol=1e-6
    )
    cli_report = json.loads((tmp_path / "cli" / "report.json").read_text())
    py_report = json.loads((tmp_path / "py" / "report.json").read_text())
    for key in ["plan", "final_losses", "iterations_run", "orientation", "frame", "backend"]:
        assert py_report[key] == cli_report[key], key
    assert reg.report["plan"] == cli_report["plan"]
    for f in ["registered.obj", "preview.png", "report.json"]:
        assert (tmp_path / "py" / f).is_file(), f


def test_the_maps_and_point_map(pair):
    source, target = pair
    (sv, _), (tv, tf) = source, target
    reg = ss.register(source, target, guidance="none", iters=60, progress=False)
    faces, bary = reg.correspondence
    assert faces.shape == (len(sv),) and bary.shape == (len(sv), 3)
    assert faces.dtype == np.int64 and bary.dtype == np.float64
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-9)
    back_faces, back_bary = reg.target_to_source
    assert back_faces.shape == (len(tv),) and back_bary.shape == (len(tv), 3)
    s2t, t2s = reg.point_map()
    assert s2t.shape == (len(sv),) and t2s.shape == (len(tv),)
    assert s2t.min() >= 0 and s2t.max() < len(tv) and t2s.max() < len(sv)
    # Each vertex is a corner of its surface point's face, the nearest one.
    assert all(s2t[i] in tf[faces[i]] for i in range(len(sv)))
    gt = np.arange(len(sv))
    surface = ss.geodesic_error(target, reg, gt)
    vertices = ss.geodesic_error(target, s2t, gt)
    points = ss.geodesic_error(target, (faces, bary), gt)
    assert surface == points
    assert set(surface) == {"n", "mean", "median", "max", "pck5", "pck10"}
    assert surface["n"] == len(sv)
    # A vertex map is the surface map rounded to a corner: close in mean.
    assert abs(vertices["mean"] - surface["mean"]) < 2.0
    # The registration beats the start (the source as it is, identity truth).
    nearest = np.argmin(((tv[None, :, :] - sv[:, None, :]) ** 2).sum(-1), axis=1)
    start = ss.geodesic_error(target, nearest, gt)
    assert surface["mean"] < start["mean"], (surface, start)


def test_geodesic_error_matches_the_cli_eval(pair_files, tmp_path, cli):
    src, tgt, gt = pair_files / "source.obj", pair_files / "target.obj", pair_files / "gt.txt"
    reg = ss.register(src, tgt, guidance="none", iters=30, progress=False)
    reg.save(tmp_path)
    done = cli("eval", "--source", src, "--target", tgt, "--pred", tmp_path / "correspondence.txt", "--gt", gt, "--json")
    assert done.returncode == 0, done.stderr
    want = json.loads(done.stdout)
    got = ss.geodesic_error(tgt, reg, gt)
    got_array = ss.geodesic_error(tgt, reg, np.loadtxt(gt, dtype=np.int64))
    assert got == got_array
    for k in ["mean", "median", "pck5", "pck10"]:
        # correspondence.txt prints 9 decimals of each barycentric: the CLI scores those.
        assert got[k] == pytest.approx(want[k], abs=1e-6), (k, got, want)


def test_landmarks_as_arrays_steer_and_are_reported(pair):
    source, target = pair
    pairs = np.array([[0, 0], [100, 100], [200, 200], [312, 312], [313, 313]])
    reg = ss.register(source, target, guidance="none", iters=60, landmarks=pairs, progress=False)
    lm = reg.report["landmarks"]
    assert len(lm["residuals"]) == 5
    assert all(np.isfinite(r["distance_x100"]) for r in lm["residuals"])


def test_plans(pair, tmp_path):
    shipped = ss.Plan()
    assert ss.Plan.from_toml(shipped.to_toml()) == shipped
    assert ss.Plan.load(REPO / "configs" / "plan.toml") == shipped
    assert "register_proxy" in shipped.summary and shipped.needs_model
    (tmp_path / "none.toml").write_text(shipped.to_toml().replace('guidance = "flow"', 'guidance = "none"'))
    plan = ss.Plan.load(tmp_path / "none.toml")
    # The orientation stage still reads the 2D model; the registration does not.
    assert plan.summary.startswith("none guidance") and plan.needs_model
    source, target = pair
    a = ss.register(source, target, plan=plan, iters=20, orientation="off", progress=False)
    b = ss.register(source, target, plan=tmp_path / "none.toml", iters=20, orientation="off", progress=False)
    np.testing.assert_array_equal(a.registered_vertices, b.registered_vertices)
    assert a.report["plan"]["guidance"] == "none"
    assert a.iterations > 0


def test_the_gil_is_released_during_the_work(pair):
    source, target = pair
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.01)

    t = threading.Thread(target=count)
    t.start()
    start = time.perf_counter()
    reg = ss.register(source, target, guidance="none", iters=400, progress=False)
    end = time.perf_counter()
    stop.set()
    t.join()
    during = [x for x in ticks if start < x < end]
    # A thread that holds the GIL for the whole call would let none through.
    assert end - start > 0.3, "the registration was too short to tell"
    assert len(during) > 0.3 * (end - start) / 0.01, (len(during), end - start)
    assert reg.iterations > 0


def test_ctrl_c_stops_a_registration_promptly(pair):
    source, target = pair
    # Python's own Ctrl-C handler, also where the test runs with SIGINT ignored (a shell's
    # background job), which would make interrupt_main() a no-op.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(1.0, _thread.interrupt_main)
    try:
        start = time.perf_counter()
        timer.start()
        # Bounded: uninterrupted, this runs for a minute or so, and the test fails.
        with pytest.raises(KeyboardInterrupt):
            ss.register(source, target, guidance="none", iters=50_000, progress=False)
        elapsed = time.perf_counter() - start
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    # 1 s until the interrupt, then the current iteration and the stage's wrap-up.
    assert elapsed < 6.0, elapsed

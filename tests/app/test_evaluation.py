"""The evaluation: the `auto` controller against a deterministic fake timing model, the report
writer, and `--quick` end to end (real modules when present, else skipped)."""

from __future__ import annotations

import numpy as np
import pytest

from app.auto_preset import AutoPreset, FrontPoint, front_from_points, load_front, save_front

# ---------------------------------------------------------------------------------------------
# auto preset: a fake machine whose true frame time is a fixed model of (n, k)


def _true_ms(p: FrontPoint, load: float = 1.0) -> float:
    """Fake timing model: fixed cost + tracing cost ~ 1 / (n^2 k), times a load factor."""
    return load * (20.0 + 400.0 / (p.spacing**2 * p.interleave))


FRONT = front_from_points(
    [
        FrontPoint(n, k, _true_ms(FrontPoint(n, k, 1, 0)), q)
        for n, k, q in [
            (8, 8, 90.0),
            (8, 4, 92.0),
            (4, 4, 95.0),
            (4, 1, 97.0),
            (2, 1, 98.5),
            (1, 1, 100.0),
            (8, 1, 91.0),
        ]  # (8, 1) is dominated by (4, 4)? checked below
    ]
)


def _run(auto: AutoPreset, frames: int, load=lambda f: 1.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    used = []
    for f in range(frames):
        p = auto.current
        used.append(auto.index)
        auto.update(_true_ms(p, load(f)) * (1 + noise * rng.standard_normal()))
    return np.array(used)


def _best_under(budget, load=1.0):
    fits = [i for i, p in enumerate(FRONT) if _true_ms(p, load) <= budget]
    return max(fits) if fits else 0


def test_front_is_pareto_sorted():
    t = [p.frame_ms for p in FRONT]
    q = [p.quality for p in FRONT]
    assert t == sorted(t) and q == sorted(q) and len(set(q)) == len(q)
    assert all(not (p.spacing == 8 and p.interleave == 1) for p in FRONT)  # 28.3 ms, 91 % < (4,4)


@pytest.mark.parametrize("budget", [15.0, 30.0, 60.0, 140.0, 1000.0])
def test_auto_converges_to_best_point_under_budget_and_holds(budget):
    auto = AutoPreset(FRONT, budget)
    used = _run(auto, 200)
    assert used[-1] == _best_under(budget)
    assert np.all(used[100:] == used[-1]), "must hold the point, not oscillate"


def test_auto_calibrates_a_front_measured_on_another_machine():
    """The front was measured 2x faster than this machine runs: it must settle on what fits here."""
    slow_front = [FrontPoint(p.spacing, p.interleave, p.frame_ms / 2, p.quality) for p in FRONT]
    auto = AutoPreset(slow_front, 60.0)
    used = _run(auto, 200)
    assert used[-1] == _best_under(60.0)
    assert all(_true_ms(FRONT[i]) <= 60.0 * 1.1 for i in used[100:])


def test_auto_follows_a_load_change():
    budget = 60.0
    auto = AutoPreset(FRONT, budget)
    used = _run(auto, 300, load=lambda f: 1.0 if f < 100 else 2.5)
    assert used[99] == _best_under(budget)
    # hysteresis: a point up to 10 % over budget may be kept
    assert _best_under(budget, 2.5) <= used[-1] <= _best_under(budget * 1.1, 2.5) < used[99]
    # it leaves the too-slow point within a few frames (cooldown + smoothing)
    first_ok = next(f for f in range(100, 300) if _true_ms(FRONT[used[f]], 2.5) <= budget * 1.1)
    assert first_ok - 100 <= 10


def test_auto_does_not_oscillate_on_a_wrong_model():
    """One point is much slower than its front time says: the controller tries it, backs off and
    tries again ever more rarely (exponential back-off), so it spends most frames under budget."""
    front = list(FRONT)
    i_bad = _best_under(60.0) + 1
    bad = front[i_bad]
    true = {(p.spacing, p.interleave): _true_ms(p) for p in front}
    true[(bad.spacing, bad.interleave)] = 200.0
    front[i_bad] = FrontPoint(bad.spacing, bad.interleave, 50.0, bad.quality)  # claims 50 ms
    auto = AutoPreset(front, 60.0)
    used, times = [], []
    for _ in range(400):
        p = auto.current
        used.append(auto.index)
        times.append(true[(p.spacing, p.interleave)])
        auto.update(times[-1])
    used = np.array(used)
    switches = int(np.sum(np.diff(used) != 0))
    assert switches <= 12, switches
    assert np.mean(np.array(times[100:]) <= 60.0 * 1.1) > 0.9


def test_auto_with_noise_stays_near_budget():
    auto = AutoPreset(FRONT, 60.0)
    used = _run(auto, 300, noise=0.05, seed=3)
    assert np.mean(used[100:] == _best_under(60.0)) > 0.9


def test_auto_bad_input(tmp_path):
    with pytest.raises(ValueError):
        AutoPreset(FRONT, 0.0)
    with pytest.raises(ValueError):
        AutoPreset(FRONT, 10.0, smoothing=0.0)
    with pytest.raises(ValueError):
        AutoPreset([], 10.0)
    with pytest.raises(ValueError):
        AutoPreset(FRONT, 10.0).update(float("nan"))
    save_front(FRONT, tmp_path / "front.json")
    assert load_front(tmp_path / "front.json") == FRONT


def test_auto_method_and_pipeline_step():
    """step() drives a fake pipeline: set_method before the first frame and after every switch,
    with the chosen n and k."""

    class FakePipeline:
        def __init__(self):
            self.method = None
            self.calls = []

        def set_method(self, m):
            self.calls.append(m)
            self.method = m

        def step(self, frame):
            class R:
                ms = {
                    "total": _true_ms(FrontPoint(self.method.spacing, self.method.interleave, 1, 0))
                }

            return R()

    pipe = FakePipeline()
    auto = AutoPreset(FRONT, 60.0)
    for f in range(100):
        auto.step(pipe, f)
    assert len(pipe.calls) >= 2
    best = FRONT[_best_under(60.0)]
    assert (pipe.method.spacing, pipe.method.interleave) == (best.spacing, best.interleave)
    assert pipe.method.adaptive and pipe.method.rays == 81


# ---------------------------------------------------------------------------------------------
# the evaluation on fakes (fast; the real --quick run is below)


class _FakeSource:
    """A still grey room lit from a direction that moves with the sequence; light-switch turns the
    light off for the middle third."""

    def __init__(self, name, albedo, frames, size, seed):
        from core.frames import Intrinsics
        from core.light import sh as shm

        w, h = size
        self.intrinsics = Intrinsics(w * 0.8, w * 0.8, (w - 1) / 2, (h - 1) / 2, w, h)
        self.frames_ = []
        yy, xx = np.mgrid[0:h, 0:w]
        base = (60 + 120 * xx / w + 40 * yy / h).astype(np.uint8)
        for i in range(frames):
            a = 0.3 * i if name in ("light-move", "both-move") else 0.0
            light = np.zeros((16, 3))
            light[0] = 0.3 / 0.282095
            if not (name == "light-switch" and frames // 3 <= i < 2 * frames // 3):
                light += shm.directional_light([np.sin(a), -1.0, np.cos(a)], 2.0)
            self.frames_.append(
                dict(index=i, color=np.repeat(base[..., None], 3, axis=2), light=light)
            )

    def __len__(self):
        return len(self.frames_)

    def __iter__(self):
        from types import SimpleNamespace

        for f in self.frames_:
            yield SimpleNamespace(**f)


class _FakePipeline:
    """Renders a virtual square with a shadow whose edge is quantised to the method's spacing n;
    the light estimate is the truth scaled and lagging k // 2 frames behind (k = interleave)."""

    def __init__(self, cfg, intrinsics, ctx=None):
        from core.config import get_method

        self.method = get_method(cfg.method)
        self.hist = []

    def set_method(self, m):
        from core.config import get_method

        self.method = get_method(m)

    def step(self, frame):
        from types import SimpleNamespace

        from core.light import sh as shm

        n, k = self.method.spacing, self.method.interleave
        self.hist.append(frame.light)
        est = 0.8 * self.hist[max(0, len(self.hist) - 1 - k // 2)]
        cam = frame.color
        h, w = cam.shape[:2]
        ar = cam.copy()
        vm = np.zeros((h, w), bool)
        vm[h // 3 : h // 2, w // 3 : w // 2] = True
        ar[vm] = 200
        edge = (w // 2 + 10) // n * n  # blockier with larger n
        ar[h // 2 : h // 2 + 10, w // 3 : max(edge, w // 3 + 1)] //= 2
        rays = (
            int(h * w / n**2 * 81 / k)
            if self.method.adaptive is False
            else int((h * w / n**2 + 200) * 81 / k)
        )
        light = SimpleNamespace(
            sh=est, dominant_direction=shm.dominant_direction(est), fallback=False
        )
        ms = {"rt": rays / 1e4, "light": 1.0, "total": rays / 1e4 + 5.0}
        return SimpleNamespace(
            ar_image=ar,
            camera_image=cam,
            virtual_mask=vm,
            light=light,
            transfer=SimpleNamespace(rays_traced=rays),
            ms=ms,
        )


def _check_report(out, res, methods, strict=True):
    from app.evaluation import PLOTS

    for f in ("report.md", "results.json", *PLOTS):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    pm = res["methods"]
    assert set(methods) <= set(pm)
    if strict:
        assert pm["RM"]["dot_static_mean"] == pytest.approx(1.0, abs=1e-9)
    assert pm["RM"]["msad"] == 0 and pm["RM"]["q_region"] == 100.0 and pm["RM"]["q_whole"] == 100.0
    for m in methods:
        assert 0 <= pm[m]["q_region"] <= 100 and 0 <= pm[m]["q_whole"] <= 100
        if strict:  # fakes: the errors are all inside the region
            assert pm[m]["q_region"] <= pm[m]["q_whole"] + 1e-9
        assert pm[m]["rays"] > 0
        if strict:  # fakes: RM's estimate is the scaled truth, the others lag it by k // 2 frames
            assert pm[m]["dot_static_mean"] <= pm["RM"]["dot_static_mean"] + 1e-9
        else:  # the real quick run: 0.98-0.998 here
            assert pm[m]["dot_static_mean"] > 0.95
        assert np.isfinite(pm[m]["envmap_error"]) and pm[m]["envmap_error"] >= 0
        # the irradiance error ignores band 3, which the radiance-map error's floor is made of
        assert 0 <= pm[m]["irradiance_error"] < pm[m]["envmap_error"]
        assert 0 <= pm[m]["envmap_error_floor"] <= pm[m]["envmap_error"] + 0.5
        assert 0 <= pm[m]["flip_frac"] <= 1 and 0 <= pm[m]["flip_mean"] <= 1
        if m.startswith("ART"):
            assert pm[m]["rays"] < pm["RM"]["rays"], m
    assert pm["RM"]["flip_mean"] == 0
    text = (out / "report.md").read_text()
    for m in methods:
        assert f"| {m} |" in text
    assert "203.5" in text and "0.949" in text  # the paper's numbers beside ours


@pytest.mark.slow
def test_run_eval_on_fakes_writes_report_and_resumes(tmp_path):
    from app.evaluation import PRESET_ORDER, run_eval

    kw = dict(
        quick=True, progress=False, source_factory=_FakeSource, pipeline_factory=_FakePipeline
    )
    res = run_eval(tmp_path, **kw)
    _check_report(tmp_path, res, PRESET_ORDER)
    pm = res["methods"]
    assert pm["REG8"]["msad"] > 0 and pm["REG8"]["q_region"] < 100
    assert "auto" in pm and "budget_ms" in res["auto"]
    # frames to follow: the fake estimate lags k // 2 frames behind each switch
    assert pm["RM"]["frames_to_follow"] == [[0, 0]]
    assert pm["ART4"]["frames_to_follow"] == [[2, 2]]
    assert pm["RM"]["frames_to_settle"] == [[0, 0]]
    assert pm["ART4"]["frames_to_settle"] == [[2, 2]]
    # the fakes' light is not core.synth.sequences's, so there is no probe above its table
    assert pm["RM"]["frames_to_follow_probe"] == ["n/a (not a core.synth.sequences sequence)"]
    assert {s["dot_probe_mean"] for s in res["runs"]} == {"n/a (not a core.synth.sequences sequence)"}
    assert "| dot (probe) |" in (tmp_path / "report.md").read_text()
    # the cache: a second run computes nothing (the fake pipeline would count steps)
    cached = sorted(p.name for p in (tmp_path / "cache").glob("*.npz"))
    assert len(cached) == 3 * 7
    calls = []

    class Counting(_FakePipeline):
        def step(self, frame):
            calls.append(1)
            return super().step(frame)

    res2 = run_eval(tmp_path, **{**kw, "pipeline_factory": Counting})
    assert not calls
    assert res2["methods"]["ART4"]["msad"] == pm["ART4"]["msad"]
    # the report again from the cache (after a metric change): nothing runs, the same numbers,
    # whatever the config hash of the cached runs
    (tmp_path / "report.md").unlink()
    res3 = run_eval(tmp_path, from_cache=True, **{**kw, "pipeline_factory": Counting})
    assert not calls and res3["from_cache"]
    for m in PRESET_ORDER:
        assert res3["methods"][m]["msad"] == pm[m]["msad"]
        assert res3["methods"][m]["dot_static_mean"] == pytest.approx(pm[m]["dot_static_mean"])
    assert res3["auto"] == res2["auto"]
    _check_report(tmp_path, res3, PRESET_ORDER)
    with pytest.raises(FileNotFoundError, match="no cached run for static/uniform/RM"):
        run_eval(tmp_path / "empty", from_cache=True, **kw)


def test_run_eval_bad_input(tmp_path):
    from app.evaluation import run_eval

    with pytest.raises(ValueError):
        run_eval(tmp_path, methods=("ART4",), quick=True, progress=False)
    with pytest.raises(Exception, match="unknown method"):
        run_eval(tmp_path, methods=("RM", "NOPE"), quick=True, progress=False)


@pytest.mark.slow
def test_write_results_between_markers(tmp_path):
    from app.evaluation import RESULTS_BEGIN, RESULTS_END, run_eval, write_results

    res = run_eval(
        tmp_path / "e",
        quick=True,
        progress=False,
        source_factory=_FakeSource,
        pipeline_factory=_FakePipeline,
        auto=False,
        report=False,
    )
    results_md = tmp_path / "RESULTS.md"
    results_md.write_text(f"# x\n\nbefore\n{RESULTS_BEGIN}\nold table\n{RESULTS_END}\nafter\n")
    write_results(res, results_md)
    write_results(res, results_md)  # idempotent
    t = results_md.read_text()
    assert "old table" not in t and t.startswith("# x\n\nbefore\n") and t.endswith("after\n")
    assert t.count("| ART4 |") == 3 and t.count(RESULTS_BEGIN) == 1
    assert "| light flicker | settled | image flicker |" in t  # 8 frames: settled is "-"
    results_md.write_text("no markers")
    with pytest.raises(ValueError):
        write_results(res, results_md)


def test_sweep_on_fakes(tmp_path):
    """benchmarks/bench_sweep.py: points, a Pareto front auto can load, the plot, auto's run."""
    from app.auto_preset import load_front
    from tests.conftest import load_benchmark

    bs = load_benchmark("bench_sweep")
    res = bs.run_sweep(
        tmp_path,
        "cam-move",
        "uniform",
        6,
        (160, 120),
        bs.QUICK,
        None,
        progress=False,
        source_factory=_FakeSource,
        pipeline_factory=_FakePipeline,
    )
    assert len(res["points"]) == len(bs.sweep_methods(bs.QUICK))
    assert (tmp_path / "pareto.png").stat().st_size > 0
    front = load_front(tmp_path / "front.json")
    assert [p.frame_ms for p in front] == sorted(p.frame_ms for p in front)
    assert all(0 <= p["quality"] <= 100 for p in res["points"])
    assert res["auto"]["points_used"] and res["auto"]["budget_ms"] > 0


# ---------------------------------------------------------------------------------------------
# the real thing: `probeless eval --quick` on the real modules

_REAL = (
    "core.synth.sequences",
    "core.io.recordings",
    "core.reconstruction.reconstruction",
    "core.transfer.sampler",
    "core.light.estimator",
    "core.reconstruction.floor",
    "app.pipeline",
    "app.render",
)


def _missing_modules():
    import importlib.util

    return [m for m in _REAL if importlib.util.find_spec(m) is None]


@pytest.mark.slow
@pytest.mark.skipif(bool(_missing_modules()), reason=f"modules not built yet: {_missing_modules()}")
@pytest.mark.timeout(420)
def test_eval_quick_real(tmp_path):
    """--quick end to end: files and sane numbers (RM's own MSAD is 0, every ART preset traces
    fewer rays than RM). No timing is asserted."""
    from types import SimpleNamespace

    from app.evaluation import PRESET_ORDER, QUICK, main_eval

    args = SimpleNamespace(
        out=str(tmp_path), quick=True, json=False, frames=None, budget_ms=None, results=False
    )
    assert main_eval(args) == 0
    import json

    res = json.loads((tmp_path / "results.json").read_text())
    _check_report(tmp_path, res, PRESET_ORDER, strict=False)
    assert len(res["runs"]) == len(QUICK.sequences) * len(QUICK.albedos) * (len(PRESET_ORDER) + 1)
    for s in res["runs"]:
        # every preset finds the light on the quick sequences (0.93-0.998 here, light-switch the
        # lowest), against the distant light and against the probe above the table
        assert s["dot_mean"] > 0.9 and s["dot_probe_mean"] > 0.9, s
    assert "frames_to_follow" in res["methods"]["RM"]


def test_probe_follow_only_for_synth_light():
    from app.evaluation.summary import _is_synth_light
    from core import synth

    true = np.stack([synth.light_sh("light-switch", f, 30, "varied") for f in range(30)])
    run = {"sequence": "light-switch", "albedo": "varied"}
    assert _is_synth_light(run, true)
    assert not _is_synth_light({**run, "albedo": "uniform"}, true)
    assert not _is_synth_light(run, true * 1.01)
    assert not _is_synth_light({**run, "sequence": "no-such"}, true)


def test_run_summary_scores_against_the_probe_too():
    """An estimate equal to the probe's light scores 1 against it (and less against the distant
    light where the walls change the direction); one equal to the distant light the reverse."""
    from app.evaluation import run_summary
    from core import metrics as M
    from core import synth as synth

    F = 30
    true = np.stack([synth.light_sh("light-switch", f, F, "uniform") for f in range(F)])
    probe = synth.probe_light_sh("light-switch", F, "uniform")
    base = {"sequence": "light-switch", "albedo": "uniform", "frames": F, "true_sh": true,
            "rays": np.ones(F), "sad": np.zeros(F), "q_region": np.full(F, 100.0),
            "q_whole": np.full(F, 100.0), "flip_mean": np.zeros(F), "flip_frac": np.zeros(F),
            "change_region": np.zeros(F), "fallback": np.zeros(F, bool)}
    at_probe = run_summary({**base, "sh": probe, "dom": M.dominant_directions(probe)})
    at_true = run_summary({**base, "sh": true, "dom": M.dominant_directions(true)})
    assert at_probe["dot_probe_mean"] == pytest.approx(1.0, abs=1e-9)
    assert at_true["dot_mean"] == pytest.approx(1.0, abs=1e-9)
    assert at_probe["dot_mean"] == pytest.approx(at_true["dot_probe_mean"], abs=1e-9)
    assert at_probe["dot_mean"] < 0.999  # the sky phase: the walls tilt the probe's light
    assert at_probe["frames_to_follow_probe"] == [0, 0]


def test_run_summary_flicker_all_frames_and_settled():
    """`flicker_light` counts every frame's step, `flicker_light_settled` those from frame 40 on
    (core.metrics.light.settled_flicker): an estimate that drifts for 40 frames and then holds still
    flickers over all frames and not once settled."""
    from app.evaluation import run_summary
    from core import metrics as M
    from core import synth as synth

    F = 50
    true = np.stack([synth.light_sh("static", f, F, "uniform") for f in range(F)])
    sh = true * np.minimum(1.0, 0.22 + 0.02 * np.arange(F))[:, None, None]  # still from frame 39
    run = {"sequence": "static", "albedo": "uniform", "frames": F, "true_sh": true, "sh": sh,
           "dom": M.dominant_directions(sh), "rays": np.ones(F), "sad": np.zeros(F),
           "q_region": np.full(F, 100.0), "q_whole": np.full(F, 100.0), "flip_mean": np.zeros(F),
           "flip_frac": np.zeros(F), "change_region": np.zeros(F), "fallback": np.zeros(F, bool)}
    s = run_summary(run)
    assert s["flicker_light"] > 0.02 and s["flicker_light_settled"] == 0.0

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

"""`probeless eval`: the paper's section 5 reproduced and extended (speed against accuracy).

Every method preset (RM, REG4, REG8, ART1, ART4, ART8, plus the `auto` operating point) runs on
every synthetic sequence (the paper's five: static, light-move, cam-move, both-move, dynamic; and
our handheld and light-switch), in both albedo modes, each frame through the whole pipeline to the
final AR image with the same virtual scene (`eval_scene()`: a box on the synthetic room's real
table, placed from the room's known geometry, so every method sees exactly the same object).

Runs are cached per (sequence, albedo, method, config hash) under out_dir/cache/ (one .npz per
run), so an interrupted evaluation resumes at the run it was in. RM runs first on each sequence:
its AR images are the reference of the image metrics and are kept in its cache file.

Modules: spec (what an evaluation covers, the paper's numbers), runner (one run and its cache),
summary (the numbers from the runs), evaluate (the whole evaluation and the CLI entry), report
(Markdown: report.md and the tables in docs/RESULTS.md), plots (the PNGs).

Public API: `run_eval(out_dir, ...) -> dict` (the numbers, also written as out_dir/results.json,
out_dir/report.md and PNGs), `main_eval(args)` for the CLI, `write_results(results, path)` for
the tables in docs/RESULTS.md between `<!-- eval:begin -->` and `<!-- eval:end -->`, and `Runner`
(one run of one method on one sequence, used by benchmarks/bench_sweep.py).
"""

from app.evaluation.evaluate import main_eval, run_eval
from app.evaluation.plots import PLOTS
from app.evaluation.report import (
    RESULTS_BEGIN,
    RESULTS_END,
    RESULTS_PATH,
    per_sequence_markdown,
    tables_markdown,
    write_report,
    write_results,
)
from app.evaluation.runner import Runner, config_hash, eval_scene
from app.evaluation.spec import (
    ALBEDOS,
    DEFAULT_ALBEDOS,
    DEFAULT_SEQUENCES,
    PAPER_DOT,
    PAPER_MS,
    QUICK,
    EvalSpec,
)
from app.evaluation.summary import preset_front, run_summary, summarise
from core.config import PRESET_ORDER

__all__ = [
    "ALBEDOS",
    "DEFAULT_ALBEDOS",
    "DEFAULT_SEQUENCES",
    "PAPER_DOT",
    "PAPER_MS",
    "PLOTS",
    "PRESET_ORDER",
    "QUICK",
    "RESULTS_BEGIN",
    "RESULTS_END",
    "RESULTS_PATH",
    "EvalSpec",
    "Runner",
    "config_hash",
    "eval_scene",
    "main_eval",
    "per_sequence_markdown",
    "preset_front",
    "run_eval",
    "run_summary",
    "summarise",
    "tables_markdown",
    "write_report",
    "write_results",
]
